"""The gen_trip event (spm_sim.events, SPMModel.trip): a unit's breaker opens.

- the scenario schema: the machine as a 1-based index or machine_NN, each unit once, never
  every unit;
- the DAE in isolation: after the trip the network solution is the one of the network
  without that unit's injection (classical units with constant-impedance loads: a linear
  Norton solve of the other units, independent of the product's Newton), the unit's rows
  read dx/dt = 0 and the Jacobian still matches the residual (finite differences, two-axis
  units with their IEEE exciters);
- a run: the unit's states frozen, P_e = Q_e = 0, no loss-of-synchronism stop on its
  account although the centre of inertia's frequency drifts (no governors), the record of
  the event, the trajectory's online mask, the measures that leave it out, and its
  controller's samples (no rejection, finite u).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from aec_node.closed_loop import ControllerBank
from aec_node.kinds import plant_scenario
from spm_analysis.damping import coi_relative, max_coi_angle_deviation
from spm_analysis.outputs import run_outputs
from spm_sim.scenario import ScenarioError, load_scenario, validate_scenario
from spm_sim.simulator import Simulator, run
from spm_sim.units import OMEGA_S

BASE = {
    "name": "gen_trip_test", "case": "case118", "dynamics": "case118_dynamics",
    "machine_model": "classical", "exciter_input": "none",
    "load_model": {"kind": "impedance"}, "h": 0.01, "dt_control": 0.01, "t_end": 2.0,
    "controllers": {"default": "none"},
}
TRIPPED = 5  # 1-based: machine_05, the 450 MW unit at bus 10 (case118's largest dispatch)


def _scenario(**changes):
    return validate_scenario({**BASE, **changes}, Path("<gen-trip-test>"))


# ----------------------------------------------------------------------------- schema
def test_the_machine_is_a_1_based_index_or_its_name():
    sc = _scenario(events=[{"t": 0.5, "kind": "gen_trip", "machine": "machine_07"}])
    assert sc.events[0].params == {"machine": 7}
    assert _scenario(events=[{"t": 0.5, "kind": "gen_trip", "machine": 54}]).events


@pytest.mark.parametrize("events, message", [
    ([{"t": 0.5, "kind": "gen_trip", "machine": 0}], "machine index 1..54"),
    ([{"t": 0.5, "kind": "gen_trip", "machine": 55}], "machine index 1..54"),
    ([{"t": 0.5, "kind": "gen_trip", "machine": "bus_10"}], "machine index 1..54"),
    ([{"t": 0.5, "kind": "gen_trip", "machine": 1.0}], "expected int"),
    ([{"t": 0.5, "kind": "gen_trip"}], "missing (required for gen_trip)"),
    ([{"t": 0.5, "kind": "gen_trip", "machine": 3, "bus": 1}], "unknown key for gen_trip"),
    ([{"t": 0.5, "kind": "gen_trip", "machine": 3},
      {"t": 0.7, "kind": "gen_trip", "machine": "machine_03"}], "tripped twice"),
    ([{"t": 0.5, "kind": "gen_trip", "machine": j} for j in range(1, 55)], "every one of"),
])
def test_a_bad_trip_is_refused(events, message):
    with pytest.raises(ScenarioError, match="events") as exc:
        _scenario(events=events)
    assert message in str(exc.value)


# ----------------------------------------------------------------------------- the DAE
def _norton_solution(sim: Simulator, online: np.ndarray) -> np.ndarray:
    """V of the network with the classical units in `online` as Norton sources
    E'/(j x'_d) in parallel with 1/(j x'_d), constant-impedance loads: one linear solve."""
    m = sim.m
    x = sim.x
    e = x[3 * m:4 * m] * np.exp(1j * x[:m])  # classical: E' along δ (E'_d = 0)
    y = sim.net.ybus().tolil()
    inj = np.zeros(sim.case.n_bus, dtype=complex)
    rows = sim.machines.bus_rows
    for j in np.flatnonzero(online):
        ys = 1.0 / (1j * sim.machines.xdp[j])
        y[rows[j], rows[j]] += ys
        inj[rows[j]] += e[j] * ys
    from scipy.sparse.linalg import spsolve

    return spsolve(y.tocsc(), inj)


def test_after_a_trip_the_network_is_the_one_without_that_units_injection():
    sim = Simulator(_scenario())
    nb = sim.case.n_bus
    v0 = sim.y[:nb] + 1j * sim.y[nb:]
    online = np.ones(sim.m, dtype=bool)
    # the check itself: the Norton solve reproduces the power-flow point with every unit
    assert np.max(np.abs(_norton_solution(sim, online) - v0)) < 1e-9
    j = TRIPPED - 1
    sim.model.trip(j, sim.x)
    y = sim.solver.solve_algebraic(sim.x, sim.y)
    online[j] = False
    v = y[:nb] + 1j * y[nb:]
    assert np.max(np.abs(v - _norton_solution(sim, online))) < 1e-9
    assert np.max(np.abs(v - v0)) > 1e-2  # a 450 MW unit's loss moves the voltages
    f, g = sim.model.residual(sim.x, y)
    m = sim.m
    assert np.max(np.abs(g)) < 1e-9
    assert all(f[k * m + j] == 0.0 for k in range(4))  # frozen: δ, ω, E'_d, E'_q
    out = sim.model.outputs(sim.x, y)
    assert out["pe"][j] == 0.0 and out["qe"][j] == 0.0
    assert np.all(out["pe"][np.arange(m) != j] != 0.0)


def test_the_jacobian_matches_the_residual_with_a_unit_out():
    # two-axis units with their IEEE exciters: the unit's exciter states freeze too
    sim = Simulator(_scenario(machine_model="two_axis", exciter_input="avr_summing"))
    model = sim.model
    j = TRIPPED - 1
    rng = np.random.default_rng(3)
    x = sim.x + 1e-3 * rng.standard_normal(model.nx)
    y = sim.y + 1e-3 * rng.standard_normal(model.ny)
    model.trip(j, x)
    frozen = model.frozen_states
    assert frozen.sum() > 4  # δ, ω, E'_d, E'_q and the exciter's states
    jac = model.jacobian(x, y).toarray()
    z = np.concatenate([x, y])
    eps = 1e-7
    fd = np.empty_like(jac)
    for k in range(len(z)):
        zp, zm = z.copy(), z.copy()
        zp[k] += eps
        zm[k] -= eps
        rp = np.concatenate(model.residual(zp[:model.nx], zp[model.nx:]))
        rm = np.concatenate(model.residual(zm[:model.nx], zm[model.nx:]))
        fd[:, k] = (rp - rm) / (2 * eps)
    assert np.max(np.abs(jac - fd)) < 1e-5
    assert not np.any(jac[:model.nx][frozen])  # its state rows: all zero
    f, _ = model.residual(x, y)
    assert not np.any(f[frozen])


# ----------------------------------------------------------------------------- a run
@pytest.fixture(scope="module")
def tripped_run():
    sc = _scenario(machine_model="two_axis", exciter_input="avr_summing", t_end=3.0,
                   events=[{"t": 0.5, "kind": "gen_trip", "machine": TRIPPED}])
    return run(sc)


def test_the_tripped_unit_is_frozen_and_injects_nothing(tripped_run):
    tr = tripped_run
    j = TRIPPED - 1
    after = tr.t >= 0.5 - 1e-9
    assert tr.diverged is None and tr.complete
    for name in ("delta", "omega", "e_q_prime", "e_d_prime", "e_fd"):
        series = getattr(tr, name)[after, j]
        assert np.all(series == series[0]), name
    assert np.all(tr.p_e[after, j] == 0.0) and np.all(tr.q_e[after, j] == 0.0)
    assert np.all(tr.p_e[~after, j] > 4.0)  # 450 MW before
    assert all(np.all(np.isfinite(getattr(tr, k))) for k in ("delta", "omega", "bus_v"))
    assert "gen_trip@machine_05" in tr.active_event[-1]


def test_the_centre_of_inertia_frequency_drifts_and_nobody_loses_synchronism(tripped_run):
    # no governors: the lost 450 MW decelerate every other unit together (expected physics);
    # the frozen unit drifts away from their centre of inertia without stopping the run
    tr = tripped_run
    online = tr.machines_online()
    j = TRIPPED - 1
    assert online[tr.t < 0.5].all() and not online[tr.t >= 0.5, j].any()
    assert online[:, np.arange(tr.n_machines) != j].all()
    from spm_sim.dynamics import case_machine_data

    h = case_machine_data("case118", "case118_dynamics").H
    w = np.where(online, h, 0.0)
    f_coi = np.sum(w * tr.omega, axis=1) / w.sum(axis=1) / OMEGA_S
    assert f_coi[-1] < -1e-3  # pu below synchronous speed at 3 s
    initial = max_coi_angle_deviation(tr.delta[:1], h)
    with_it = max_coi_angle_deviation(tr.delta, h)
    without = max_coi_angle_deviation(tr.delta, h, online)
    # rad: the frozen angle would dominate (and would have stopped the run beyond π)
    assert without - initial < 1.0 and with_it > math.pi
    assert np.all(coi_relative(tr.omega, h, online)[tr.t >= 0.5, j] == 0.0)


def test_the_event_record_names_the_unit(tripped_run):
    (ev,) = tripped_run.events
    assert (ev.kind, ev.bus, ev.value) == ("gen_trip", 10, 5.0)
    assert ev.t == pytest.approx(0.5) and "machine=5" in ev.description
    assert tripped_run.trips() == {4: pytest.approx(0.5)}


def test_the_paper_outputs_leave_the_tripped_unit_out(tripped_run):
    tr = tripped_run
    q = run_outputs(tr)["q_e"]
    keep = np.arange(tr.n_machines) != TRIPPED - 1
    expect = np.mean(np.abs(tr.q_e[-1, keep] - tr.q_e[0, keep]))
    assert q.mean_error[-1] == pytest.approx(expect, rel=1e-12)
    assert q.mean_error[0] == 0.0


def test_a_controller_of_a_tripped_unit_keeps_answering():
    sc = load_scenario("s2_fault_bus1").with_(
        t_end=1.0, events=[{"t": 0.3, "kind": "gen_trip", "machine": TRIPPED}])
    sc = plant_scenario(sc)
    bank = ControllerBank.build(sc, record=True)
    tr = run(sc, bank, "aec")
    assert tr.diverged is None
    assert np.all(np.isfinite(tr.u))
    ctrl = bank.controllers[TRIPPED - 1]
    assert ctrl.rejected_inputs == 0
    # it sees P_e = Q_e = 0 and its frozen ω and E'_q; its u reaches a frozen unit
    statuses = bank.statuses[TRIPPED - 1]
    assert len(statuses) == len(tr.t) and None not in statuses
    assert math.isfinite(float(tr.u[-1, TRIPPED - 1]))
