"""The ROS 2 / DDS environment of the project's processes (no ROS import).

Fast DDS in LOCALHOST discovery mode only probes 32 participants (environment-facts.md), too
few for 1 simulator + 54 controllers + recorder: large runs use the shipped XML profile
(config/dds/fastdds_localhost.xml: SHM + UDPv4 on 127.0.0.1, unicast discovery with a larger
peer range) with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT.
"""

from __future__ import annotations

import os
import random
from collections.abc import Mapping
from pathlib import Path

from spm_sim.paths import config_dir

DDS_PROFILE = "dds/fastdds_localhost.xml"
MAX_DOMAIN_ID = 101  # the portable range on Linux is 0..101


def random_domain_id(rng: random.Random | None = None) -> int:
    return (rng or random).randint(1, MAX_DOMAIN_ID)


def ros_environment(
    domain_id: int,
    *,
    many_participants: bool = True,
    base: Mapping[str, str] | None = None,
) -> dict[str, str]:
    """Environment for a project process: its domain, loopback only, the rmw we ship."""
    if not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise ValueError(f"ROS_DOMAIN_ID must be in 0..{MAX_DOMAIN_ID}, got {domain_id}")
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    env.pop("ROS_STATIC_PEERS", None)
    if many_participants:
        profile = dds_profile_path()
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"
        env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(profile)
        env["RMW_FASTRTPS_USE_QOS_FROM_XML"] = "0"
    else:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        env.pop("FASTDDS_DEFAULT_PROFILES_FILE", None)
    return env


def dds_profile_path() -> Path:
    path = config_dir() / DDS_PROFILE
    if not path.is_file():
        raise FileNotFoundError(f"Fast DDS profile not found: {path}")
    return path
