"""ament_python package spm_aec: the grid simulator (spm_sim) and controllers (aec_node)."""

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
    packages=find_packages(include=["spm_sim", "spm_sim.*", "aec_node", "aec_node.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/config/scenarios", glob("config/scenarios/*.yaml")),
        (f"share/{PACKAGE}/config/case118", glob("config/case118/*")),
        (f"share/{PACKAGE}/config/dds", glob("config/dds/*.xml")),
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
            "simulator = spm_sim.node:main",
            "controller = aec_node.node:main",
            "controller_composed = aec_node.node:main_composed",
            "composed = aec_node.node:main_system",
            "recorder = spm_sim.runtime.recorder:main",
            "launch_system = spm_sim.runtime.launcher:main",
            "spm_aec = spm_sim.cli:main",
        ],
    },
)
