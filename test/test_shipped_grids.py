"""The benchmark grids a fresh clone runs (config/scenarios/<grid>.yaml on the PSS/E files
under config/grids/, fetched by `./spm setup`): the files are the pinned ones, each shipped
grid scenario runs offline with every controller kind, and NPCC runs with a controller
process per machine (48) with the in-process closed loop's numbers."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from conftest import load_script
from mcap_fixtures import read_topic

from aec_node.closed_loop import run_closed_loop
from spm_runtime.dds import free_domain_id, processes_in_domain
from spm_sim import interface
from spm_sim.paths import config_dir
from spm_sim.scenario import load_scenario
from spm_sim.units import OMEGA_S

PARAMS = config_dir() / "controllers.yaml"
# shipped scenario -> its machines
GRID_SCENARIOS = {"ieee14": 5, "kundur": 4, "npcc": 48, "wecc": 29}


def test_the_grid_files_are_the_pinned_ones():
    fetch = load_script("fetch_grids")
    assert fetch.missing() == [], "run ./spm setup (scripts/fetch_grids.py)"


@pytest.mark.parametrize("kind", ["none", "aec", "rnc"])
@pytest.mark.parametrize("name", sorted(GRID_SCENARIOS))
def test_grid_scenario_runs_offline_with_each_kind(name, kind):
    sc = load_scenario(name)
    fault = sc.events[0]
    assert fault.kind == "bus_fault" and sc.machine_model == "genrou"
    run = run_closed_loop(sc.with_horizon(fault.t + 2.0), PARAMS,
                          kinds=[kind] * GRID_SCENARIOS[name])
    assert run.diverged is None
    assert run.omega.shape[1] == GRID_SCENARIOS[name]
    assert np.all(np.isfinite(run.omega)) and np.all(np.isfinite(run.bus_v))
    moved = np.max(np.abs(run.omega)) / OMEGA_S
    assert moved > 1e-3  # the fault swings the machines
    if kind != "none":
        assert np.max(np.abs(run.u)) > 1e-3  # the controllers act


@pytest.mark.ros
@pytest.mark.slow
def test_npcc_with_a_controller_process_per_machine_equals_the_in_process_loop(tmp_path):
    out = tmp_path / "npcc.mcap"
    domain = free_domain_id()
    t_end = 1.5  # past the fault (1.0 s) and its clearing (1.1 s)
    done = subprocess.run([sys.executable, "-m", "spm_runtime.launcher", "npcc",
                           "--controller", "aec", "--t-end", str(t_end), "--output", str(out),
                           "--domain-id", str(domain)], capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr[-3000:]
    assert "controllers aec (48 processes)" in done.stdout
    assert processes_in_domain(domain) == []
    snapshots = read_topic(out, interface.SNAPSHOT)
    assert len(snapshots) == round(t_end / 0.01) + 1
    reference = run_closed_loop(load_scenario("npcc").with_horizon(t_end), PARAMS,
                                kinds=["aec"] * 48)
    for name in ("omega", "bus_v", "e_fd", "u"):
        ros = np.array([getattr(s, name) for s in snapshots])
        np.testing.assert_allclose(ros, getattr(reference, name), rtol=0, atol=1e-9,
                                   err_msg=name)
    assert np.abs(np.array([s.u for s in snapshots])).max() > 1e-3
