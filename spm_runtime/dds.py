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
import tempfile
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


# Discovery through a server (eProsima Fast DDS documentation, "Discovery Server"): every
# participant of a run announces itself to one server participant instead of to every probed
# port of every other, and learns from it only the participants whose topics it shares.
DISCOVERY_MODES = ("server", "peers")  # a launched run's: through a server, or probing peers
DISCOVERY_ROLES = ("server", "client", "observer")
# a port of the domain's own range that RTPS never assigns: its well-known ports are
# 7400 + 250 d + {0, 1} (multicast) and + 10 + 2 i, + 11 + 2 i (participant i's unicast)
DISCOVERY_SERVER_OFFSET = 2
LOOPBACK = "127.0.0.1"


def discovery_server_port(domain_id: int) -> int:
    """The UDP port of a domain's discovery server on this host (one per domain: an observer
    needs only the domain id to find it)."""
    if not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise ValueError(f"ROS_DOMAIN_ID must be in 0..{MAX_DOMAIN_ID}, got {domain_id}")
    return RTPS_PORT_BASE + RTPS_DOMAIN_GAIN * domain_id + DISCOVERY_SERVER_OFFSET


def discovery_profile(role: str, domain_id: int) -> str:
    """The shipped profile with discovery through the domain's server on 127.0.0.1: the
    server itself ("server"), a run's process ("client": learns the participants it shares a
    topic with), or a tool that must see the whole graph, such as ``ros2 topic list`` or a
    test's probe ("observer": Fast DDS's SUPER_CLIENT)."""
    if role not in DISCOVERY_ROLES:
        raise ValueError(f"discovery role must be one of {DISCOVERY_ROLES}, got {role!r}")
    port = str(discovery_server_port(domain_id))
    ET.register_namespace("", FASTDDS_NS)
    tree = ET.parse(dds_profile_path(), parser=ET.XMLParser(
        target=ET.TreeBuilder(insert_comments=True)))
    q = lambda tag: f"{{{FASTDDS_NS}}}{tag}"  # noqa: E731

    def loopback_locators(parent: ET.Element) -> None:
        locator = ET.SubElement(ET.SubElement(parent, q("locator")), q("udpv4"))
        ET.SubElement(locator, q("address")).text = LOOPBACK
        ET.SubElement(locator, q("port")).text = port

    for builtin in tree.getroot().iter(q("builtin")):
        for peers in builtin.findall(q("initialPeersList")):
            builtin.remove(peers)  # no probing: the server is the only peer
        config = ET.SubElement(builtin, q("discovery_config"))
        protocol = {"server": "SERVER", "client": "CLIENT", "observer": "SUPER_CLIENT"}[role]
        ET.SubElement(config, q("discoveryProtocol")).text = protocol
        if role == "server":
            loopback_locators(ET.SubElement(builtin, q("metatrafficUnicastLocatorList")))
        else:
            loopback_locators(ET.SubElement(config, q("discoveryServersList")))
    ET.indent(tree, "  ")
    header = (f"<!-- Generated by spm_runtime.dds.discovery_profile from {DDS_PROFILE}: "
              f"{role} of the discovery server of ROS_DOMAIN_ID {domain_id} "
              f"({LOOPBACK}:{port}) -->\n")
    return header + ET.tostring(tree.getroot(), encoding="unicode") + "\n"


def write_discovery_profile(role: str, domain_id: int, directory: Path | None = None) -> Path:
    """The profile as a file (Fast DDS reads profiles from files only): in ``directory``, or
    in this user's directory of generated profiles (its content depends only on role and
    domain, so concurrent writers write the same bytes)."""
    directory = directory or generated_profiles_dir()
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"discovery_{role}_domain{domain_id}.xml"
    text = discovery_profile(role, domain_id)
    if not path.is_file() or path.read_text() != text:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        tmp.replace(path)  # atomic: a process reading it never sees half a file
    return path


def generated_profiles_dir() -> Path:
    return Path(tempfile.gettempdir()) / f"spm_aec-dds-{os.getuid()}"


def discovery_server_running(domain_id: int) -> bool:
    """Whether something holds the domain's discovery-server port on this host."""
    return discovery_server_port(domain_id) in _bound_udp_ports()


def observer_environment(domain_id: int, base: Mapping[str, str] | None = None,
                         ) -> dict[str, str]:
    """Environment for a tool that watches a launched run on this host (``ros2 topic echo``,
    Foxglove's bridge, a test's probe): the run's domain and, when the domain has a discovery
    server, the whole graph through it; otherwise the shipped profile's peer probing (a run
    with ``--discovery peers``, a composed run)."""
    if not discovery_server_running(domain_id):
        return ros_environment(domain_id, base=base)
    return ros_environment(domain_id, base=base,
                           profile=write_discovery_profile("observer", domain_id))
