"""A run across hosts for real: three network namespaces ("hosts") on a bridge, the simulator
and its recording on one, the 54 controllers split over the other two by a deployment file,
each host started with the project's own commands (spm_aec run --deployment on the
simulator's host, spm_aec host on the others). Root only (CI runs as root): skipped when not
root and not under CI; under CI a namespace that cannot be made is a failure."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from netns import NetnsHosts, make_hosts

from aec_node.closed_loop import run_closed_loop
from spm_analysis.runs import read_run
from spm_runtime.dds import deployment_profile, free_domain_id, ros_environment
from spm_runtime.links import TRACE_ATTACHMENT
from spm_sim.paths import config_dir
from spm_sim.scenario import load_scenario

pytestmark = [pytest.mark.ros, pytest.mark.slow]

SCENARIO = "s2_fault_bus1"
T_END = "0.6"  # the fault (0.2 s) and its clearing (0.45 s)
SHARES = {"east": "1-27", "west": "28-54"}
HERE = Path(__file__).resolve().parent
RUN = [SCENARIO, "--controller", "aec", "--t-end", T_END]
WEST_DELAY_S = 0.002


@pytest.fixture
def hosts():
    net = make_hosts(["grid", *SHARES])
    yield net
    net.remove()


@pytest.fixture
def two_hosts():
    net = make_hosts(["a", "b"])
    yield net
    net.remove()


def run_across_hosts(net: NetnsHosts, tmp: Path) -> dict:
    deployment = tmp / "deployment.yaml"
    deployment.write_text(yaml.safe_dump({
        "domain_id": free_domain_id(), "simulator": "grid",
        "hosts": {"grid": {"address": net.addresses["grid"]},
                  **{name: {"address": net.addresses[name], "machines": [share]}
                     for name, share in SHARES.items()}},
        # west's link delays its commands (a deployment's filters reach the simulator)
        "links": {"seed": 2}}))
    doc = yaml.safe_load(deployment.read_text())
    doc["hosts"]["west"]["links"] = {"command": {"delay": WEST_DELAY_S}}
    deployment.write_text(yaml.safe_dump(doc))
    python = [sys.executable, "-m"]
    # the run's key file stays on grid; each other host gets its machines' key files only
    run_key = tmp / "run.key"
    subprocess.run([*python, "spm_runtime.auth", "new", str(run_key)], check=True)
    for name, share in SHARES.items():
        subprocess.run([*python, "spm_runtime.auth", "machines", str(run_key),
                        str(tmp / f"{name}_keys"), "--machines", share], check=True)
    agents = {name: subprocess.Popen(
        net.command(name, [*python, "spm_runtime.host", "--deployment", str(deployment),
                           "--name", name, "--keys", str(tmp / f"{name}_keys"),
                           "--wait", "300", *RUN,
                           "--log-dir", str(tmp / name)]),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
        for name in SHARES}
    out = tmp / "run.mcap"
    try:
        launcher = subprocess.run(
            net.command("grid", [*python, "spm_runtime.launcher", *RUN, "--deployment",
                                 str(deployment), "--key-file", str(run_key),
                                 "--output", str(out),
                                 "--log-dir", str(tmp / "grid")]),
            capture_output=True, text=True, timeout=600)
        logs = {name: agent.communicate(timeout=120)[0] for name, agent in agents.items()}
    finally:
        for agent in agents.values():
            if agent.poll() is None:
                agent.kill()
                agent.wait()
    return {"launcher": launcher, "agents": agents, "logs": logs, "mcap": out,
            "traffic": {name: net.traffic_bytes(name) for name in SHARES}}


def test_controllers_on_two_other_hosts_give_the_one_host_numbers_and_leave_nothing(
        hosts, tmp_path):
    run = run_across_hosts(hosts, tmp_path)
    launcher = run["launcher"]
    assert launcher.returncode == 0, launcher.stdout + launcher.stderr[-4000:]
    for name, agent in run["agents"].items():
        assert agent.returncode == 0, f"{name}: {run['logs'][name][-3000:]}"
        assert "run ended" in run["logs"][name]
    # each controller ran on its own host: its log is in that host's directory only
    for name, share in SHARES.items():
        low, high = map(int, share.split("-"))
        share = list(range(low, high + 1))
        assert f"host {name} ({hosts.addresses[name]}): controllers of machines {share}" \
            in run["logs"][name]
        logs = sorted(p.name for p in (tmp_path / name).glob("controller_*.log"))
        assert logs == [f"controller_{j:02d}.log" for j in share]
        received, sent = run["traffic"][name]
        assert received > 100_000 and sent > 100_000  # 61 steps x 27 samples, each way
    assert not list((tmp_path / "grid").glob("controller_*.log"))
    # the numbers: bit for bit those of the one-host loop (the in-process reference, which
    # the one-host ROS run reproduces: test/test_runtime.py)
    recorded = read_run(run["mcap"], allow_incomplete=False)
    scenario = load_scenario(SCENARIO).with_horizon(float(T_END))
    reference = run_closed_loop(scenario, config_dir() / "controllers.yaml", kinds=["aec"] * 54)
    for name in ("omega", "bus_v", "e_fd", "u"):
        assert np.array_equal(getattr(recorded, name), getattr(reference, name)), name
    assert np.abs(recorded.u).max() > 1e-4  # the controllers did act
    # west's commands, and only west's, waited in the deployment's link filter
    with run["mcap"].open("rb") as fh:
        trace = {a.name: a.data for a in make_reader(fh).iter_attachments()}[TRACE_ATTACHMENT]
    waits: dict[bool, list[int]] = {True: [], False: []}
    for row in csv.DictReader(io.StringIO(trace.decode())):
        west = int(row["machine"]) >= 28
        if row["direction"] == "command" and row["delivered_ns"] not in ("", "-1"):
            waits[west].append(int(row["delivered_ns"]) - int(row["sent_ns"]))
    assert min(waits[True]) >= WEST_DELAY_S * 1e9
    # east's pass at once (a median: a loaded machine can pause the process between the
    # trace's two clock readings)
    assert np.median(waits[False]) < 0.1 * WEST_DELAY_S * 1e9
    hosts.remove()
    assert hosts.existing() == []  # namespaces and their links gone


def test_the_generated_profile_pairs_across_hosts_and_a_whitelist_would_not(two_hosts, tmp_path):
    """Why the deployment profile has no interface whitelist: with each host's own address
    whitelisted, discovery traffic crosses the link but the participants never pair."""
    net, domain = two_hosts, free_domain_id()
    base = deployment_profile([net.addresses["a"], net.addresses["b"]], 20)
    seen = {}
    for variant in ("generated", "whitelist"):
        envs = {}
        for name in ("a", "b"):
            text = base if variant == "generated" else base.replace(
                "<type>UDPv4</type>", "<type>UDPv4</type><interfaceWhiteList><address>"
                f"{net.addresses[name]}</address></interfaceWhiteList>")
            profile = tmp_path / f"{variant}_{name}.xml"
            profile.write_text(text)
            envs[name] = ros_environment(domain, profile=profile)
        before = net.traffic_bytes("b")[1]
        talker = subprocess.Popen(net.command("b", [sys.executable, str(HERE / "netns_pair.py"),
                                                    "talker", "8"]), env=envs["b"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        listener = subprocess.run(net.command("a", [sys.executable, str(HERE / "netns_pair.py"),
                                                    "listener", "6"]), env=envs["a"],
                                  capture_output=True, text=True, timeout=120)
        talker.wait(timeout=60)
        assert listener.returncode == 0, listener.stderr[-2000:]
        seen[variant] = json.loads(listener.stdout.strip().splitlines()[-1])
        seen[variant]["sent_bytes"] = net.traffic_bytes("b")[1] - before
    assert seen["generated"]["received"] > 10 and seen["generated"]["first_after_s"] < 3
    assert seen["whitelist"]["received"] == 0
    assert seen["whitelist"]["sent_bytes"] > 10_000  # discovery did cross the link
