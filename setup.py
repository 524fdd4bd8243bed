"""ament_python package spm_aec: plant (spm_sim), controllers (aec_node), ROS 2 runtime
(spm_runtime) and analysis (spm_analysis), one layer each (docs/design.md)."""

import xml.etree.ElementTree as ET
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "spm_aec"
# package.xml is the one place for the version.
VERSION = ET.parse(Path(__file__).with_name("package.xml")).getroot().findtext("version")

setup(
    name=PACKAGE,
    version=VERSION,
    packages=find_packages(include=["spm_sim", "spm_sim.*", "aec_node", "aec_node.*",
                                    "spm_runtime", "spm_runtime.*", "spm_analysis",
                                    "spm_analysis.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/config/scenarios", glob("config/scenarios/*.yaml")),
        (f"share/{PACKAGE}/config/case118", glob("config/case118/*")),
        # the benchmark grids' files, once `./spm setup` fetched them (scripts/fetch_grids.py)
        *[(f"share/{PACKAGE}/{d.rstrip('/')}", glob(f"{d}*"))
          for d in sorted(glob("config/grids/*/"))],
        (f"share/{PACKAGE}/config/dds", glob("config/dds/*.xml")),
        (f"share/{PACKAGE}/config/deployments", glob("config/deployments/*.yaml")),
        (f"share/{PACKAGE}/docs", ["docs/evaluation_differences.md"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="spm_aec maintainers",
    maintainer_email="maintainers@spm-aec.invalid",
    description="Structure-preserving grid simulator and decentralized adaptive excitation "
    "controllers as ROS 2 nodes",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "simulator = spm_runtime.simulator_node:main",
            "controller = spm_runtime.controller_node:main",
            "controller_composed = spm_runtime.controller_node:main_composed",
            "composed = spm_runtime.composed:main",
            "recorder = spm_runtime.recorder:main",
            "launch_system = spm_runtime.launcher:main",
            "host = spm_runtime.host:main",
            "discovery_server = spm_runtime.discovery:serve",
            "spm_aec = spm_analysis.cli:main",
        ],
        # controller kinds (aec_node.kinds): other packages add theirs to the same group
        "spm_aec.controllers": [
            "aec = aec_node.aec:AdaptiveExcitationController",
            "rnc = aec_node.rnc:FeedbackLinearizingController",
            "none = aec_node.base:NoController",
        ],
    },
)
