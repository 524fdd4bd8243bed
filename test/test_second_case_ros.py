"""A second grid through ROS: IEEE 14 (ANDES's PSS/E raw file, typical dynamics by
scripts/make_case118_dynamics.py --case), one simulator and a controller process per machine
on loopback. Each controller reads only its own machine's topics (the local-information
graph, as test_runtime.py checks it on case118), and the recorded run equals the in-process
closed loop to 1e-9."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import load_script
from mcap_fixtures import read_topic
from test_runtime import assert_local_information_graph, wait_for_line

from aec_node.closed_loop import run_closed_loop
from spm_runtime.dds import free_domain_id, observer_environment, processes_in_domain
from spm_sim import interface
from spm_sim.case import load_case
from spm_sim.paths import config_dir
from spm_sim.scenario import load_scenario

pytestmark = [pytest.mark.ros, pytest.mark.slow]

HERE = Path(__file__).resolve().parent
PARAMS = config_dir() / "controllers.yaml"


@pytest.fixture(scope="module")
def ieee14_scenario(andes_ready, tmp_path_factory) -> Path:
    raw = load_script("andes_pf_oracle").andes_case_dir() / "ieee14" / "ieee14.raw"
    work = tmp_path_factory.mktemp("ieee14")
    dyn = work / "ieee14_dynamics.yaml"
    load_script("make_case118_dynamics").write_dynamics(str(raw), dyn)
    case = load_case(str(raw))
    bus = int(case.bus["BUS_I"][int(np.argmax(case.bus["PD"]))])
    path = work / "ieee14_fault.yaml"
    path.write_text(yaml.safe_dump({
        "name": "ieee14_fault", "case": str(raw), "dynamics": str(dyn),
        "machine_model": "two_axis", "exciter_input": "controller_es",
        "load_model": {"kind": "impedance"}, "h": 0.01, "dt_control": 0.01, "t_end": 30.0,
        "controllers": {"default": "aec"},
        "events": [{"t": 0.2, "kind": "bus_fault", "bus": bus, "r": 0.0, "x": 1.0e-4},
                   {"t": 0.3, "kind": "fault_clear", "bus": bus}]}))
    return path


def test_ieee14_local_information_graph_and_in_process_numbers(ieee14_scenario, tmp_path):
    n_machines = load_case(load_scenario(ieee14_scenario).case).n_gen
    assert n_machines == 5
    out = tmp_path / "ieee14.mcap"
    domain = free_domain_id()
    run = subprocess.Popen([sys.executable, "-m", "spm_runtime.launcher", str(ieee14_scenario),
                            "--output", str(out), "--domain-id", str(domain)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for_line(out.with_suffix(".logs") / "simulator.log", "running", 300)
        probe = subprocess.run([sys.executable, str(HERE / "ros_graph_probe.py"), "graph",
                                str(n_machines)], env=observer_environment(domain),
                               capture_output=True, text=True, timeout=120)
    finally:
        run.send_signal(signal.SIGINT)
        stdout, stderr = run.communicate(timeout=180)
    assert probe.returncode == 0, probe.stderr
    assert run.returncode == 130, stdout + stderr[-3000:]
    assert processes_in_domain(domain) == []
    assert_local_information_graph(json.loads(probe.stdout.strip().splitlines()[-1]),
                                   n_machines)
    # the steps recorded before Ctrl-C equal the in-process closed loop's
    snapshots = read_topic(out, interface.SNAPSHOT)
    steps = len(snapshots)
    assert steps > 40  # past the fault and its clearing
    horizon = (steps - 1) * 0.01
    reference = run_closed_loop(load_scenario(ieee14_scenario).with_horizon(horizon), PARAMS,
                                kinds=["aec"] * n_machines)
    for name in ("omega", "bus_v", "e_fd", "u"):
        ros = np.array([getattr(s, name) for s in snapshots])
        np.testing.assert_allclose(ros, getattr(reference, name)[:steps], rtol=0, atol=1e-9,
                                   err_msg=name)
    assert np.abs(np.array([s.u for s in snapshots])).max() > 1e-4  # the controllers acted
