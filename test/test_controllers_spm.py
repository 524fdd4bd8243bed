"""Controllers in closed loop with the structure-preserving simulator (spm_sim.simulator):
a two-machine case of this test's own (test/data/controllers_two_machine: machine 1 with an
AC4C exciter on a lossy line to a load bus, two lines to a stiff 5000 MVA machine) and the
118-bus system. Skipped with the reason when the simulator core cannot be imported.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from aec_node.controllers import STATUS_OK, LocalMachineParams, make_controller
from aec_node.estimators import dq_voltages, solve_transient_voltages
from spm_sim.units import OMEGA_S

try:
    from spm_sim.scenario import load_scenario
    from spm_sim.simulator import Simulator
except ImportError as exc:  # the simulator core is written by another helper
    pytest.skip(f"spm_sim.simulator not importable: {exc}", allow_module_level=True)

ROOT = Path(__file__).resolve().parents[1]
TWO_MACHINE = ROOT / "test" / "data" / "controllers_two_machine" / "fault_bus2.yaml"
PARAM_NAMES = ("x_d", "x_q", "x_d_p", "x_q_p", "T_d0_p", "T_q0_p", "H")


@dataclass
class ClosedLoopRun:
    t: np.ndarray
    omega: np.ndarray  # (time, machine)
    e_q: np.ndarray
    bus_v: np.ndarray
    u: np.ndarray
    estimates: list[np.ndarray]  # per machine, (time, 5) for AEC
    statuses: set


def run_closed_loop(scenario, kind: str | None = None, settings: dict | None = None,
                    param_factor: float = 1.0, t_end: float | None = None) -> ClosedLoopRun:
    """Lockstep loop: each controller gets only its machine's measurement and parameters."""
    sc = scenario
    if kind is not None:
        sc = sc.with_(controllers={"default": kind})
    if t_end is not None:
        sc = sc.with_(t_end=t_end)
    sim = Simulator(sc)
    ctrls = []
    for j in range(sim.n_machines):
        p = LocalMachineParams.from_object(sim.machine_params(j))
        p = p.scaled(dict.fromkeys(PARAM_NAMES, param_factor))
        ctrls.append(make_controller(sc.controller_kind(j), p, settings or {}, sc.dt_control))
    rows = {"t": [], "omega": [], "e_q": [], "bus_v": [], "u": []}
    est: list[list] = [[] for _ in ctrls]
    statuses = set()
    while not sim.done:
        ms = sim.measurements()
        answers = [c.update(ms.local(j)) for j, c in enumerate(ctrls)]
        u = np.array([a[0] for a in answers])
        statuses |= {a[1] for a in answers}
        snap = sim.snapshot()
        for key, value in (("t", sim.t), ("omega", snap.omega), ("e_q", snap.e_q_prime),
                           ("bus_v", snap.bus_v), ("u", u)):
            rows[key].append(value)
        for j, c in enumerate(ctrls):
            est[j].append(c.diagnostics()["estimates"] or [0.0] * 5)
        sim.advance(u)
    return ClosedLoopRun(*(np.array(rows[k]) for k in ("t", "omega", "e_q", "bus_v", "u")),
                         [np.array(e) for e in est], statuses)


def swing_decay_ratio(run: ClosedLoopRun, clear: float) -> float:
    """max |ω| (all machines) over the last second / over the first second after clearing."""
    first = (run.t >= clear) & (run.t < clear + 1.0)
    last = run.t >= run.t[-1] - 1.0
    return float(np.max(np.abs(run.omega[last])) / np.max(np.abs(run.omega[first])))


@pytest.fixture(scope="module")
def two_machine():
    return load_scenario(TWO_MACHINE)


def test_algebraic_estimator_reproduces_the_simulators_e_q(two_machine):
    """Oracle: the simulator's own E'_q against eq. (1) inverted from its P_e, Q_e, V_t, δ̃."""
    sim = Simulator(two_machine)
    for _ in range(30):  # into the fault: V_t, δ̃ far from the equilibrium
        sim.advance(np.zeros(sim.n_machines))
    ms = sim.measurements()
    for j in range(sim.n_machines):
        p = sim.machine_params(j)
        v_d, v_q = dq_voltages(ms.v_t[j], ms.delta_rel[j])
        _, e_q = solve_transient_voltages(ms.p_e[j], ms.q_e[j], v_d, v_q, p.x_d_p, p.x_q_p)
        assert e_q == pytest.approx(ms.e_q_prime[j], abs=1e-8)


@pytest.mark.parametrize("kind", ["aec", "rnc", "none"])
def test_controllers_zero_at_the_initial_equilibrium(two_machine, kind):
    run = run_closed_loop(two_machine.with_(events=[], t_end=1.0), kind)  # no disturbance
    assert np.max(np.abs(run.u)) < 1e-9
    assert run.statuses == {STATUS_OK}


@pytest.mark.parametrize("kind", ["aec", "rnc", "none"])
def test_two_machine_fault_is_survived_and_damped(two_machine, kind):
    run = run_closed_loop(two_machine, kind)
    assert run.statuses == {STATUS_OK}
    assert np.max(np.abs(run.omega[:, 0])) > 0.5  # the fault did shake machine 1
    assert swing_decay_ratio(run, 0.35) < 0.1
    assert np.max(np.abs(run.u)) <= 0.1 + 1e-12  # the default output limit


def test_aec_estimates_bounded_on_two_machine(two_machine):
    run = run_closed_loop(two_machine, "aec")
    est = run.estimates[0]
    assert np.all(np.isfinite(est)) and np.max(np.abs(est)) < 1.0
    last = run.t >= run.t[-1] - 1.0
    assert np.max(np.ptp(est[last], axis=0)) < 1e-3


@pytest.mark.parametrize("factor", [0.7, 1.3])
def test_aec_with_30_percent_parameter_errors_on_two_machine(two_machine, factor):
    settings = {"estimator": {"source": "algebraic"}, "aec": {"initial_estimates": "nominal"}}
    run = run_closed_loop(two_machine, "aec", settings, param_factor=factor)
    assert run.statuses == {STATUS_OK}
    assert swing_decay_ratio(run, 0.35) < 0.1


S2 = ROOT / "config" / "scenarios" / "s2_fault_bus1.yaml"


def mean_errors(run: ClosedLoopRun) -> dict[str, float]:
    """Time averages of the paper's mean errors V_t^n (118 buses) and S_ω^n (54 machines)."""
    return {"v_t": float(np.mean(np.abs(run.bus_v - run.bus_v[0]))),
            "s_omega": float(np.mean(np.abs(run.omega))) / OMEGA_S,
            "e_q": float(np.mean(np.abs(run.e_q - run.e_q[0])))}


@pytest.fixture(scope="module")
def case118_s2() -> dict[str, ClosedLoopRun]:
    """Scenario 2 of the paper (fault at bus 1, 0.2-0.45 s), 10 s, AEC and none (~5 s each)."""
    sc = load_scenario(S2)
    return {kind: run_closed_loop(sc, kind) for kind in ("aec", "none")}


def test_case118_s2_aec_survives_with_bounded_estimates(case118_s2):
    run = case118_s2["aec"]
    assert run.t[-1] == pytest.approx(9.99)  # no SimulationDiverged
    assert run.statuses == {STATUS_OK}
    est = np.concatenate(run.estimates)
    assert np.all(np.isfinite(est)) and np.max(np.abs(est)) < 1.0
    assert swing_decay_ratio(run, 0.45) < 0.1


def test_case118_s2_aec_regulates_better_than_the_exciters_alone(case118_s2):
    """Measured on this model: smaller mean V_t, S_ω and E'_q deviations than 'none'."""
    aec, none = mean_errors(case118_s2["aec"]), mean_errors(case118_s2["none"])
    for key in ("v_t", "s_omega", "e_q"):
        assert aec[key] < none[key], key


@pytest.mark.parametrize("factor,source", [(0.7, "algebraic"), (0.7, "measured"),
                                           (1.3, "algebraic"),
                                           (1.3, "measured")])
def test_case118_s2_aec_with_30_percent_parameter_errors(factor, source):
    """The robustness claim on the 118-bus system: every controller's parameters off by ±30%
    (with the algebraic source, E'_q is also estimated with the wrong x'_d, x'_q); ~3 s each."""
    run = run_closed_loop(load_scenario(S2), "aec", {"estimator": {"source": source}},
                          param_factor=factor)
    assert run.t[-1] == pytest.approx(9.99)
    assert swing_decay_ratio(run, 0.45) < 0.1


@pytest.mark.parametrize("kind", ["rnc"])
def test_case118_s2_rnc_survives(kind):
    run = run_closed_loop(load_scenario(S2), kind)
    assert run.t[-1] == pytest.approx(9.99)
    assert np.max(np.abs(run.u)) <= 0.1 + 1e-12
