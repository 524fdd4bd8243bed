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
q = lambda tag: f"{{{FASTDDS_NS}}}{tag}"  # noqa: E731  (an element name in the profile's namespace)

# rmw_fastrtps keeps the ROS graph (node names, their topics) in a topic of its own that every
# participant writes and reads: each one republishes its whole list of entities whenever one of
# its nodes makes a publisher or subscription, to every other participant. None of a run's own
# processes asks for the graph (they count matched endpoints, which DDS keeps without it), so
# their graph readers are put in a partition no writer uses: what they write still reaches the
# tools that read it (``ros2 node list``, a test's probe, `spm_aec observe`).
GRAPH_TOPIC = "ros_discovery_info"  # rmw_fastrtps_shared_cpp/src/participant.cpp
UNREAD_PARTITION = "spm_aec_graph_unread"


def shipped_profile_tree() -> ET.ElementTree:
    ET.register_namespace("", FASTDDS_NS)
    return ET.parse(dds_profile_path(), parser=ET.XMLParser(
        target=ET.TreeBuilder(insert_comments=True)))


def leave_graph_unread(tree: ET.ElementTree) -> None:
    """The graph topic's reader (rmw_fastrtps picks a reader profile by topic name) in a
    partition that matches no writer."""
    reader = ET.SubElement(tree.getroot().find(q("profiles")), q("data_reader"),
                           profile_name=GRAPH_TOPIC)
    names = ET.SubElement(ET.SubElement(ET.SubElement(reader, q("qos")), q("partition")),
                          q("names"))
    ET.SubElement(names, q("name")).text = UNREAD_PARTITION


def profile_text(tree: ET.ElementTree, what: str) -> str:
    ET.indent(tree, "  ")
    return (f"<!-- Generated by spm_runtime.dds from {DDS_PROFILE}: {what} -->\n"
            + ET.tostring(tree.getroot(), encoding="unicode") + "\n")


def run_peers_profile() -> str:
    """The shipped profile for a run's own processes (discovery by probing peers)."""
    tree = shipped_profile_tree()
    leave_graph_unread(tree)
    return profile_text(tree, "a run's processes, probing peers; the graph left unread")


def write_profile(path: Path, text: str) -> Path:
    """A generated profile as a file (Fast DDS reads profiles from files only), replaced
    atomically: a process reading it never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.is_file() or path.read_text() != text:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        tmp.replace(path)
    return path


def deployment_profile(addresses: Sequence[str], peer_range: int) -> str:
    """The shipped profile made for hosts: UDPv4 on every interface, the hosts' addresses as
    initial peers, ``peer_range`` participant ids probed on each."""
    if not addresses or peer_range < 1:
        raise ValueError("a deployment profile needs host addresses and a peer range >= 1")
    tree = shipped_profile_tree()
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
    return profile_text(tree, f"a deployment's processes, hosts {', '.join(addresses)}")


def write_deployment_profile(path: Path, addresses: Sequence[str], peer_range: int) -> Path:
    return write_profile(path, deployment_profile(addresses, peer_range))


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
    test's probe ("observer": Fast DDS's SUPER_CLIENT, the only role that reads the graph
    topic)."""
    if role not in DISCOVERY_ROLES:
        raise ValueError(f"discovery role must be one of {DISCOVERY_ROLES}, got {role!r}")
    port = str(discovery_server_port(domain_id))
    tree = shipped_profile_tree()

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
    if role != "observer":  # a run's own process
        leave_graph_unread(tree)
    return profile_text(tree, f"{role} of the discovery server of ROS_DOMAIN_ID {domain_id} "
                              f"({LOOPBACK}:{port})")


def write_discovery_profile(role: str, domain_id: int, directory: Path | None = None) -> Path:
    """The profile as a file (Fast DDS reads profiles from files only): in ``directory``, or
    in this user's directory of generated profiles (its content depends only on role and
    domain, so concurrent writers write the same bytes)."""
    directory = directory or generated_profiles_dir()
    return write_profile(directory / f"discovery_{role}_domain{domain_id}.xml",
                         discovery_profile(role, domain_id))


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
