"""Typical dynamic data for any case (scripts/make_case118_dynamics.py --case): the file it
writes for another case loads, the simulator starts at rest, and a run without events stays
there. The cases are ANDES's MATPOWER files (its venv's package data), case300 and the
2224-bus GB network, whose power flow meets the round-off floor (spm_sim/powerflow.py)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from conftest import load_script

from spm_sim.scenario import load_scenario
from spm_sim.simulator import Simulator
from spm_sim.units import OMEGA_S


@pytest.fixture(scope="module")
def andes_cases(andes_ready):
    return load_script("andes_pf_oracle").andes_case_dir()


@pytest.mark.parametrize("name", ["matpower/case300.m", "GBnetwork/GBnetwork.m"])
def test_typical_dynamics_start_at_rest_and_stay(name, andes_cases, tmp_path):
    case = str(andes_cases / name)
    dyn = tmp_path / "dynamics.yaml"
    n_units, n_pos = load_script("make_case118_dynamics").write_dynamics(case, dyn)
    doc = yaml.safe_load(dyn.read_text())
    assert len(doc["units"]) == n_units and 0 < n_pos <= n_units
    scenario = tmp_path / "flat.yaml"
    scenario.write_text(yaml.safe_dump({
        "name": "flat", "case": case, "dynamics": str(dyn), "machine_model": "two_axis",
        "exciter_input": "controller_es", "load_model": {"kind": "impedance"}, "h": 0.01,
        "dt_control": 0.01, "t_end": 0.2, "controllers": {"default": "none"}}))
    sim = Simulator(load_scenario(scenario))
    assert sim.m == n_units
    assert sim.initial_mismatch < 1e-8
    while not sim.done:
        sim.advance()
    speed_deviation = sim.x[sim.m:2 * sim.m]  # rad/s from synchronous speed
    assert np.max(np.abs(speed_deviation)) < 1e-9 * OMEGA_S
