"""The ROS 2 / DDS environment of the project's processes (no ROS import).

With ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, rmw_fastrtps announces a participant to the
discovery ports of the first 32 participant indices on 127.0.0.1 only (ros2/rmw_fastrtps,
rmw_fastrtps_shared_cpp/src/participant.cpp: ``udp_transport->maxInitialPeersRange = 32``),
too few for 1 simulator + 54 controllers + recorder + launcher: large runs use the shipped
XML profile (config/dds/fastdds_localhost.xml: UDPv4 on 127.0.0.1, unicast discovery with a
larger peer range) with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT.

Across hosts (spm_runtime.deployment) the profile is generated from the shipped one: the same
transport, heartbeats and type-propagation settings, but no interface whitelist (with one,
discovery packets crossed between two network namespaces and the participants never paired:
test/test_multihost.py) and every host's address as a fixed discovery peer, probed over the
participant ids the deployment needs (docs/network.md).
"""

from __future__ import annotations

import contextlib
import os
import random
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path

from spm_sim.paths import config_dir

DDS_PROFILE = "dds/fastdds_localhost.xml"
MAX_DOMAIN_ID = 101  # the portable range on Linux is 0..101


# RTPS well-known ports (DDS-RTPS 2.x, 9.6.1.1): domain d uses 7400 + 250 d + offsets
RTPS_PORT_BASE, RTPS_DOMAIN_GAIN = 7400, 250


def _bound_udp_ports() -> set[int]:
    ports: set[int] = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        with contextlib.suppress(OSError):
            for line in Path(table).read_text().splitlines()[1:]:
                local = line.split()[1]
                ports.add(int(local.rsplit(":", 1)[1], 16))
    return ports


def domains_in_use() -> set[int]:
    """ROS domains with a DDS participant on this host (a UDP port in the domain's range)."""
    used = set()
    for port in _bound_udp_ports():
        if port >= RTPS_PORT_BASE:
            used.add((port - RTPS_PORT_BASE) // RTPS_DOMAIN_GAIN)
    return used


def free_domain_id(rng: random.Random | None = None) -> int:
    """A random ROS_DOMAIN_ID that nobody on this host uses now (nor its neighbours: up to 160
    participants, a domain's unicast ports reach into the next one's range).

    Why: two runs on the same domain exchange samples (measurements, commands, snapshots)
    and corrupt each other's recordings and controller states; a plain random choice
    collides often when several runs share a host. (Two runs starting in the same instant can
    still pick the same domain: this check is not a lock.)
    """
    rng = rng or random.Random()
    used = domains_in_use()
    candidates = [d for d in range(1, MAX_DOMAIN_ID + 1)
                  if not {d - 1, d, d + 1} & used]
    if not candidates:
        candidates = [d for d in range(1, MAX_DOMAIN_ID + 1) if d not in used]
    if not candidates:
        raise RuntimeError("every ROS_DOMAIN_ID 1..101 is in use on this host")
    return rng.choice(candidates)


def processes_in_domain(domain: int) -> list[int]:
    """PIDs of the live processes (but this one) whose environment sets this ROS_DOMAIN_ID:
    a run's processes, when the domain was chosen free for it (free_domain_id)."""
    needle = f"ROS_DOMAIN_ID={domain}".encode()
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if needle in (entry / "environ").read_bytes().split(b"\0"):
                found.append(int(entry.name))
        except OSError:
            continue
    return found


def ros_environment(
    domain_id: int,
    *,
    many_participants: bool = True,
    base: Mapping[str, str] | None = None,
    profile: Path | None = None,
) -> dict[str, str]:
    """Environment for a project process: its domain, loopback only, the rmw we ship."""
    if not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise ValueError(f"ROS_DOMAIN_ID must be in 0..{MAX_DOMAIN_ID}, got {domain_id}")
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    env.pop("ROS_STATIC_PEERS", None)
    if many_participants:
        profile = profile or dds_profile_path()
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


FASTDDS_NS = "http://www.eprosima.com"


def deployment_profile(addresses: Sequence[str], peer_range: int) -> str:
    """The shipped profile made for hosts: UDPv4 on every interface, the hosts' addresses as
    initial peers, ``peer_range`` participant ids probed on each."""
    if not addresses or peer_range < 1:
        raise ValueError("a deployment profile needs host addresses and a peer range >= 1")
    ET.register_namespace("", FASTDDS_NS)
    tree = ET.parse(dds_profile_path(), parser=ET.XMLParser(
        target=ET.TreeBuilder(insert_comments=True)))
    q = lambda tag: f"{{{FASTDDS_NS}}}{tag}"  # noqa: E731
    for transport in tree.getroot().iter(q("transport_descriptor")):
        for whitelist in transport.findall(q("interfaceWhiteList")):
            transport.remove(whitelist)
        transport.find(q("transport_id")).text = "spm_udp_hosts"
        transport.find(q("maxInitialPeersRange")).text = str(int(peer_range))
    for ref in tree.getroot().iter(q("userTransports")):
        ref.find(q("transport_id")).text = "spm_udp_hosts"
    for peers in tree.getroot().iter(q("initialPeersList")):
        peers.clear()
        for address in addresses:
            locator = ET.SubElement(peers, q("locator"))
            ET.SubElement(ET.SubElement(locator, q("udpv4")), q("address")).text = address
    ET.indent(tree, "  ")
    header = ("<!-- Generated by spm_runtime.dds.deployment_profile from "
              f"{DDS_PROFILE} for hosts {', '.join(addresses)} -->\n")
    return header + ET.tostring(tree.getroot(), encoding="unicode") + "\n"


def write_deployment_profile(path: Path, addresses: Sequence[str], peer_range: int) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(deployment_profile(addresses, peer_range))
    return path
