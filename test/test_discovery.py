"""Discovery through a server (spm_runtime.discovery, spm_runtime.dds.discovery_profile): the
generated profiles, and real Fast DDS participants in separate processes finding each other
through a server process only; `spm_aec observe` gives a tool the run's environment."""

from __future__ import annotations

import json
import select
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from spm_runtime.dds import (
    FASTDDS_NS,
    GRAPH_TOPIC,
    MAX_DOMAIN_ID,
    RTPS_DOMAIN_GAIN,
    RTPS_PORT_BASE,
    UNREAD_PARTITION,
    dds_profile_path,
    discovery_profile,
    discovery_server_port,
    discovery_server_running,
    free_domain_id,
    ros_environment,
    write_discovery_profile,
)

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from ros_peer import as_dict, sample  # noqa: E402

Q = lambda tag: f"{{{FASTDDS_NS}}}{tag}"  # noqa: E731


def rtps_ports(domain: int, participants: int = 120) -> set[int]:
    """The well-known RTPS ports of a domain (DDS-RTPS 2.x, 9.6.1.1): multicast discovery and
    user traffic, then each participant's unicast pair."""
    base = RTPS_PORT_BASE + RTPS_DOMAIN_GAIN * domain
    return {base, base + 1} | {base + 10 + 2 * i for i in range(participants)} | {
        base + 11 + 2 * i for i in range(participants)}


def test_the_server_port_is_the_domains_own_and_no_participant_ever_takes_it():
    ports = [discovery_server_port(d) for d in range(MAX_DOMAIN_ID + 1)]
    assert len(set(ports)) == len(ports)
    for domain, port in enumerate(ports):
        assert RTPS_PORT_BASE + RTPS_DOMAIN_GAIN * domain < port < RTPS_PORT_BASE + (
            RTPS_DOMAIN_GAIN * (domain + 1))
        assert port not in rtps_ports(domain)
    with pytest.raises(ValueError, match=r"0\.\.101"):
        discovery_server_port(102)


@pytest.mark.parametrize("role, protocol", [("server", "SERVER"), ("client", "CLIENT"),
                                            ("observer", "SUPER_CLIENT")])
def test_each_role_is_the_shipped_profile_with_discovery_through_the_server(role, protocol):
    root = ET.fromstring(discovery_profile(role, 42))
    builtin = next(root.iter(Q("builtin")))
    assert builtin.find(Q("initialPeersList")) is None  # no probing of participant ports
    config = builtin.find(Q("discovery_config"))
    assert config.find(Q("discoveryProtocol")).text == protocol
    where = builtin if role == "server" else config
    tag = "metatrafficUnicastLocatorList" if role == "server" else "discoveryServersList"
    udp = where.find(Q(tag)).find(Q("locator")).find(Q("udpv4"))
    assert (udp.find(Q("address")).text, int(udp.find(Q("port")).text)) == (
        "127.0.0.1", discovery_server_port(42))
    # everything else as shipped: the loopback transport, no type propagation, heartbeats
    text = discovery_profile(role, 42)
    for kept in ("<address>127.0.0.1</address>", "fastdds.type_propagation", "spm_aec_writer"):
        assert kept in text
    # only an observer reads the ROS graph topic; a run's own processes leave it unread
    unread = [r for r in root.iter(Q("data_reader"))
              if r.get("profile_name") == GRAPH_TOPIC
              and UNREAD_PARTITION in [n.text for n in r.iter(Q("name"))]]
    assert len(unread) == (0 if role == "observer" else 1)
    with pytest.raises(ValueError, match="role"):
        discovery_profile("peer", 42)


def test_a_publisher_and_an_observer_meet_only_through_the_server(tmp_path, processes):
    """Real participants, separate processes: a client publishes, an observer (SUPER_CLIENT)
    receives the exact message; neither probes any other participant's port."""
    domain = free_domain_id()
    env = {role: ros_environment(domain, profile=write_discovery_profile(role, domain,
                                                                         tmp_path))
           for role in ("server", "client", "observer")}
    server = processes.start([sys.executable, "-m", "spm_runtime.discovery"], env["server"])
    topic = "/machine_54/measurement"
    processes.start([sys.executable, str(HERE / "ros_peer.py"), "pub", topic], env["client"])
    sub = processes.start([sys.executable, str(HERE / "ros_peer.py"), "sub", topic],
                          env["observer"])
    out, err = sub.communicate(timeout=60)
    assert sub.returncode == 0, err
    assert json.loads(out.strip().splitlines()[-1]) == as_dict(sample())
    assert server.poll() is None  # it serves until stopped


def test_a_second_server_on_the_same_domain_leaves_the_first_serving(tmp_path, processes):
    domain = free_domain_id()
    env = ros_environment(domain, profile=write_discovery_profile("server", domain, tmp_path))
    first = processes.start([sys.executable, "-m", "spm_runtime.discovery"], env)
    give_up = time.monotonic() + 30
    while not discovery_server_running(domain) and time.monotonic() < give_up:
        time.sleep(0.1)
    second = processes.start([sys.executable, "-m", "spm_runtime.discovery"], env)
    ready, _, _ = select.select([second.stderr], [], [], 60)
    line = second.stderr.readline() if ready else ""
    assert "is taken: another run on ROS_DOMAIN_ID" in line
    assert first.poll() is None and second.poll() is None  # both until stopped
    processes.stop_all()
    assert first.returncode == 0 and second.returncode == 0


def observed_profile(domain: int) -> Path:
    done = subprocess.run([*SPM_AEC_OBSERVE, str(domain)], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    exports = dict(line.removeprefix("export ").split("=", 1)
                   for line in done.stdout.splitlines())
    assert exports["ROS_DOMAIN_ID"] == str(domain)
    return Path(exports["FASTDDS_DEFAULT_PROFILES_FILE"])


SPM_AEC_OBSERVE = [sys.executable, "-m", "spm_analysis.cli", "observe"]


def test_observe_prints_the_environment_or_runs_a_command_in_it(tmp_path, processes):
    domain = free_domain_id()
    assert observed_profile(domain) == dds_profile_path()  # no server: the peers' profile
    env = ros_environment(domain, profile=write_discovery_profile("server", domain, tmp_path))
    processes.start([sys.executable, "-m", "spm_runtime.discovery"], env)
    give_up = time.monotonic() + 30
    while not discovery_server_running(domain) and time.monotonic() < give_up:
        time.sleep(0.1)
    profile = observed_profile(domain)
    assert "<discoveryProtocol>SUPER_CLIENT</discoveryProtocol>" in profile.read_text()
    ran = subprocess.run([*SPM_AEC_OBSERVE, str(domain), "--", sys.executable, "-c",
                          "import os; print(os.environ['FASTDDS_DEFAULT_PROFILES_FILE'])"],
                         capture_output=True, text=True, timeout=60)
    assert ran.returncode == 0 and ran.stdout.strip() == str(profile)
    bad = subprocess.run([*SPM_AEC_OBSERVE, "500"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "0..101" in bad.stderr and "Traceback" not in bad.stderr
