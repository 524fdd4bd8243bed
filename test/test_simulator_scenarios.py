"""Scenario files: the three paper scenarios run to 10 s with constant E_fd and with the IEEE
exciters and behave physically; malformed files give errors naming file, key and expectation."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import numpy as np
import pytest
import yaml

from spm_sim.scenario import ScenarioError, load_scenario, scenario_dir
from spm_sim.simulator import Simulator, run
from spm_sim.units import OMEGA_S

log = logging.getLogger(__name__)
SCENARIOS = ("s1_line_outage", "s2_fault_bus1", "s3_multiple_faults")


@pytest.mark.parametrize("exciter_input", ["none", "avr_summing"])
@pytest.mark.parametrize("name", SCENARIOS)
def test_paper_scenario_runs_and_is_physical(name, exciter_input):
    sc = load_scenario(name).with_(exciter_input=exciter_input)
    res = run(sc)
    log.info("%s / %s: %s", name, exciter_input,
             "stable" if res.diverged is None else f"diverged {res.diverged}")
    for arr in (res.omega, res.v_t, res.q_e, res.e_fd, res.bus_v):
        assert np.all(np.isfinite(arr))
    assert [round(e.t, 6) for e in res.events] == [round(e.t, 6) for e in sc.events]
    if res.diverged is not None:
        assert res.diverged["machines"] and 0.2 <= res.diverged["t"] <= sc.t_end
        return
    assert res.t[-1] == pytest.approx(10.0)
    # before the first event nothing moves
    pre = res.t < 0.2 - 1e-9
    assert np.max(np.abs(res.omega[pre])) < 1e-9
    # the disturbance does something, and dies down (|S_ω| small and no longer growing)
    assert np.max(np.abs(res.omega)) / OMEGA_S > 1e-4
    last, mid = res.t > 8.0, (res.t > 3.0) & (res.t < 5.0)
    swing_late = np.ptp(res.omega[last], axis=0).max()
    assert swing_late < np.ptp(res.omega[mid], axis=0).max()
    assert swing_late / OMEGA_S < 1e-3
    assert res.bus_v[-1].min() > 0.85 and res.bus_v[-1].max() < 1.15
    # energy balance at the end: generation = load + losses, generation ~ initial
    assert abs(res.p_e[-1].sum() - res.p_e[0].sum()) < 0.02 * res.p_e[0].sum()
    if name == "s3_multiple_faults":
        # load shed with constant P_m and no governor: the system speeds up and stays faster
        h = np.ones(res.omega.shape[1])
        assert np.mean(res.omega[last] @ h) > 0
    if exciter_input == "none":
        assert np.ptp(res.e_fd, axis=0).max() == 0.0  # constant E_fd


# -- malformed files -------------------------------------------------------------------
def _write(tmp_path: Path, change: dict | None = None, drop: str | None = None) -> Path:
    doc = yaml.safe_load((scenario_dir() / "s2_fault_bus1.yaml").read_text())
    doc.update(change or {})
    if drop:
        doc.pop(drop)
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


@pytest.mark.parametrize(("change", "key", "what"), [
    ({"horizon": 3}, "horizon", "unknown key"),
    ({"h": "fast"}, "h", "expected a number"),
    ({"h": -0.01}, "h", "> 0"),
    ({"dt_control": 0.015}, "dt_control", "multiple of h"),
    ({"t_end": 10.005}, "t_end", "multiple of dt_control"),
    ({"machine_model": "sixth_order"}, "machine_model", "expected one of"),
    ({"exciter_input": "pss"}, "exciter_input", "expected one of"),
    ({"load_model": {"kind": "zip", "p_z": 0.5}}, "load_model", "must be 1"),
    ({"controllers": {"default": "pid"}}, "controllers.default", "expected one of"),
    ({"controllers": {"machine_99": "aec"}}, "controllers.machine_99", "1..54"),
    ({"events": [{"t": 0.2, "kind": "bus_fault", "bus": 1000}]}, "events[0].bus",
     "does not exist"),
    ({"events": [{"t": 12.0, "kind": "bus_fault", "bus": 1}]}, "events[0].t",
     "outside the horizon"),
    ({"events": [{"t": 0.2, "kind": "earthquake"}]}, "events[0].kind", "expected one of"),
    ({"events": [{"t": 0.2, "kind": "line_outage", "from_bus": 1, "to_bus": 69}]}, "events[0]",
     "no branch 1-69"),
    ({"events": [{"t": 0.2, "kind": "load_shed", "bus": 33, "fraction": 1.5}]},
     "events[0].fraction", "0 < fraction <= 1"),
    ({"events": [{"t": 0.2, "kind": "bus_fault", "bus": 1, "z": 0.1}]}, "events[0].z",
     "unknown key"),
    ({"case": "case9999"}, "case", "no such file or directory"),
    ({"runtime": [1, 2]}, "runtime", "mapping"),
])
def test_malformed_scenario_error_names_file_key_and_expectation(tmp_path, change, key, what):
    p = _write(tmp_path, change)
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    msg = str(info.value)
    assert str(p) in msg and f"'{key}'" in msg and what in msg, msg


def test_missing_required_key(tmp_path):
    with pytest.raises(ScenarioError, match=r"'t_end': missing"):
        load_scenario(_write(tmp_path, drop="t_end"))


def test_runtime_mapping_passes_through(tmp_path):
    rt = {"deadline_s": 0.5, "anything": {"nested": [1, 2]}}
    sc = load_scenario(_write(tmp_path, {"runtime": rt}))
    assert sc.runtime == rt


def test_shipped_scenarios_validate():
    for name in SCENARIOS:
        sc = load_scenario(name)
        assert sc.t_end == 10.0 and sc.h == 0.01 and sc.substeps == 1
        assert sc.controller_kind(0) == "aec"
    s3 = load_scenario("s3_multiple_faults")
    assert [e.kind for e in s3.events].count("load_shed") == 3


def test_a_scenario_copy_is_the_same_scenario():
    # Scenario.with_ re-validates every field: the normalized form must come back unchanged
    # (ideal sensors once came back as sensors on with nothing to do, docs/design.md)
    for name in SCENARIOS:
        sc = load_scenario(name)
        copy = sc.with_()
        for field in dataclasses.fields(sc):
            if field.name != "source":
                assert getattr(copy, field.name) == getattr(sc, field.name), (name, field.name)


def test_load_scale_scales_every_load_and_dispatch_and_starts_in_equilibrium():
    base = load_scenario("s2_fault_bus1")
    with pytest.raises(ScenarioError, match="load_scale"):
        base.with_(load_scale=0.0)
    ref = Simulator(base)
    heavy = Simulator(base.with_(load_scale=1.2))
    assert heavy.case.bus["PD"] == pytest.approx(1.2 * ref.case.bus["PD"])
    assert heavy.case.gen["PG"] == pytest.approx(1.2 * ref.case.gen["PG"])
    # the power flow is solved again: the slack unit takes the losses' change, the machines
    # start at rest at the new point
    assert heavy.initial_mismatch < 1e-9
    losses = {s: float(np.sum(s.pf.pg) - np.sum(s.case.bus["PD"]) / 100.0) for s in (ref, heavy)}
    assert losses[heavy] > losses[ref] > 0
    assert base.with_(load_scale=1.0).to_document() == base.to_document()
    # a loading the machines cannot hold (case118's units at 80 % load: two would start more
    # than pi from the centre of inertia) is said before any step, naming the unit
    with pytest.raises(ValueError, match=r"load_scale 0.8\): at the power flow, machine_\d\d "
                                         r"\(bus \d+\) would start .* no operating point"):
        Simulator(base.with_(load_scale=0.8))
