"""Small-signal analysis of dyr dynamics (GENROU, GENCLS, TGOV1, EXDC2, IEEEX1) without an
oracle: the linearization against central differences of the model's own residual and
measurements, the linear model against the nonlinear simulator, the limit refusals, the
bank protocol (spm_sim.banks) and ``spm_aec eig`` on the shipped Kundur and NPCC scenarios.
ANDES's EIG on the same files: test_andes_eig_dyr.py."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
from test_small_signal import predicted_against_run

from aec_node import small_signal as closed
from spm_analysis import eig_cli
from spm_sim.banks import bank_groups, bank_states
from spm_sim.paths import config_dir
from spm_sim.scenario import load_scenario
from spm_sim.simulator import Simulator
from spm_sim.small_signal import (
    MEASUREMENT_QUANTITIES,
    _state_info,
    limit_margin,
    linearize,
)

FD_STEP = 1e-6
EPS = 1e-3  # rad/s on one machine's speed: small enough to stay linear


def _scenario(name: str, **extra):
    """A shipped dyr scenario without its fault, every unit on its dyr exciter."""
    return load_scenario(name).with_(exciter_input="avr_summing", events=[],
                                     controllers={"default": "none"}, **extra)


def _full_jacobian_fd(model, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """d[f; g]/d[x; y] by central differences of SPMModel.residual."""
    nx = model.nx
    z0 = np.concatenate([x, y])
    jac = np.empty((len(z0), len(z0)))
    for k in range(len(z0)):
        h = FD_STEP * max(1.0, abs(z0[k]))
        zp, zm = z0.copy(), z0.copy()
        zp[k] += h
        zm[k] -= h
        fp, gp = model.residual(zp[:nx], zp[nx:])
        fm, gm = model.residual(zm[:nx], zm[nx:])
        jac[:, k] = (np.concatenate([fp, gp]) - np.concatenate([fm, gm])) / (2 * h)
    return jac


@pytest.mark.parametrize("name", ["kundur", "npcc", "wecc"])
def test_state_matrix_equals_central_differences_of_the_reduced_residual(name):
    """A = f_x - f_y g_y^-1 g_x from the analytic Jacobian against the same reduction of a
    central-difference Jacobian of the residual (GENROU with saturation on NPCC, GENCLS,
    TGOV1, EXDC2's speed output, IEEEX1; WECC's IEEEG1, EXST1, ESST3A's stator-fed source,
    ESDC2A and its stabilizers)."""
    sim = Simulator(_scenario(name))
    plant = linearize(sim)
    model, keep, nx = sim.model, plant.keep, sim.model.nx
    jac = _full_jacobian_fd(model, sim.x, sim.y)
    fx, fy, gx, gy = jac[:nx, :nx], jac[:nx, nx:], jac[nx:, :nx], jac[nx:, nx:]
    a_fd = fx[np.ix_(keep, keep)] - fy[keep] @ np.linalg.solve(gy, gx[:, keep])
    err = np.abs(plant.a - a_fd) / np.maximum(1.0, np.abs(plant.a))
    worst = np.unravel_index(np.argmax(err), err.shape)
    print(f"{name}: {plant.n} states, max |A - A_fd|/max(1, |A|) {err.max():.1e} (row "
          f"{plant.states.names[worst[0]]}, column {plant.states.names[worst[1]]})")
    assert err.max() < 1e-6
    kinds = set(plant.states.kind)
    assert {"delta", "omega", "ed_p", "eq_p", "psi_kd", "psi_kq", "exciter",
            "governor"} <= kinds
    if name == "wecc":
        assert sim.model.stabilizers and len(set(plant.states.machine)) == sim.m


def test_gencls_units_keep_only_their_rotor_states():
    sim = Simulator(_scenario("npcc"))
    plant = linearize(sim)
    cls = np.flatnonzero(sim.model.mach.p.classical)
    assert len(cls) == 21
    for j in cls:
        own = {plant.states.kind[i] for i in np.flatnonzero(plant.states.machine == j)}
        assert own == {"delta", "omega", "governor"} or own == {"delta", "omega"}
    # 48 δ, ω; 27 GENROU × 4 fluxes; 24 IEEEX1 × its states; 29 TGOV1 × 2
    n_exc = sum(g.bank.n_states for g in sim.model.groups)
    assert plant.n == 2 * 48 + 4 * 27 + n_exc + 2 * 29


def test_measurement_matrix_equals_central_differences_of_the_measurements():
    """C (GENROU's P_e, Q_e; EXDC2's E_fd = ω E_FD) against the simulator's measurements with
    the network re-solved, every state column."""
    sim = Simulator(_scenario("kundur"))
    plant = linearize(sim)
    x0, y0 = sim.x.copy(), sim.y.copy()

    def meas_at(x: np.ndarray) -> np.ndarray:
        sim.x, sim.y = x, sim.solver.solve_algebraic(x, y0)
        ms = sim.measurements()
        return np.column_stack([getattr(ms, q) for q in MEASUREMENT_QUANTITIES]).ravel()

    worst = 0.0
    for col, k in enumerate(plant.keep):
        dx = np.zeros_like(x0)
        dx[k] = FD_STEP
        num = (meas_at(x0 + dx) - meas_at(x0 - dx)) / (2 * FD_STEP)
        worst = max(worst, float(np.max(np.abs(plant.c[:, col] - num))))
    sim.x, sim.y = x0, y0
    print(f"kundur: max |C - C_fd| {worst:.1e}")
    assert worst < 1e-6


@pytest.mark.parametrize(("exciter_input", "kind"), [("avr_summing", "none"),
                                                  ("controller_es", "aec")])
def test_linear_model_predicts_the_nonlinear_simulator_on_kundur(exciter_input, kind):
    """Machine 2's speed moved by 1e-3 rad/s, network re-solved, 3 s simulated; the linear
    loop (the plant alone with its exciters, or the AEC as each machine's excitation
    system) stepped as the simulator steps (trapezoid, u held) predicts every plant state."""
    sc = load_scenario("kundur").with_(exciter_input=exciter_input, events=[], t_end=3.0,
                                       controllers={"default": kind}, solver={"tol": 1e-12})
    sim = Simulator(sc)
    plant = linearize(sim)
    ctrls = closed.build_controllers(sim, config_dir() / "controllers.yaml")
    _, got, want = predicted_against_run(sim, plant, ctrls, sim.m + 1, EPS)
    got, want = got[:, :plant.n], want[:, :plant.n]  # the plant's states
    kinds = np.array(plant.states.kind)
    for k in sorted(set(kinds)):
        sel = kinds == k
        amp = float(np.max(np.abs(got[:, sel])))
        err = float(np.max(np.abs(got[:, sel] - want[:, sel])))
        print(f"kundur {exciter_input}/{kind} {k}: {err / amp:.1e} of {amp:.1e}")
        assert err <= 2e-3 * amp, (k, err, amp)


def test_input_matrix_equals_central_differences_of_the_residual():
    """B: u through EXDC2's summing junction (avr_summing) and straight to E_fd (the AEC
    as the excitation system, controller_es); on WECC through EXST1, ESST3A and ESDC2A
    beside their stabilizers' V_SS."""
    for name, exciter_input, kind in (("kundur", "avr_summing", "none"),
                                      ("kundur", "controller_es", "aec"),
                                      ("wecc", "avr_summing", "none")):
        sc = load_scenario(name).with_(exciter_input=exciter_input, events=[],
                                       controllers={"default": kind})
        sim = Simulator(sc)
        plant = linearize(sim)
        model = sim.model
        for j in range(sim.m):
            u = np.zeros(sim.m)
            u[j] = FD_STEP
            model.u = u
            fp = model.residual(sim.x, sim.y)[0]
            model.u = -u
            fm = model.residual(sim.x, sim.y)[0]
            model.u = np.zeros(sim.m)
            num = ((fp - fm) / (2 * FD_STEP))[plant.keep]
            assert np.any(num != 0.0)
            assert np.allclose(plant.b[:, j], num, atol=1e-7), (exciter_input, j)


def test_refuses_a_governor_valve_at_its_limit_naming_the_state():
    sim = Simulator(_scenario("kundur"))
    gov = sim.model.governors[0]
    unit = 2
    gov.bank.p.VMAX[unit] = gov.bank.tm0[unit]  # the valve sits on V_MAX at the point
    machine = int(gov.units[unit]) + 1
    with pytest.raises(ValueError, match=rf"non-windup limit \(e\.g\. TGOV1\.P_v\[{machine}\]"):
        linearize(sim)
    plant = linearize(sim, require_inactive_limits=False)
    assert plant.limits.n_at_limit == 1 and plant.limits.worst_state == f"TGOV1.P_v[{machine}]"


def test_refuses_an_exciter_regulator_at_its_limit_naming_the_state():
    sim = Simulator(_scenario("kundur"))
    grp = sim.model.groups[0]
    bank, unit = grp.bank, 1
    vr = sim.x[grp.offset + bank.state_index(unit, "V_R")]
    bank.params["V_RMIN"][unit] = vr
    machine = int(grp.units[unit]) + 1
    with pytest.raises(ValueError, match=rf"\(e\.g\. {bank.KIND}\.V_R\[{machine}\]\)"):
        linearize(sim)


def test_bank_protocol_names_states_of_banks_it_does_not_know():
    """A bank family SPMModel does not have yet: its groups are found under any list
    attribute, its states named from STATE_ORDER, from state_labels(), or generically."""
    state_major = SimpleNamespace(n_states=6, n_units=3, STATE_ORDER=("a", "b"))
    assert bank_states(state_major) == [(0, "a"), (1, "a"), (2, "a"), (0, "b"), (1, "b"),
                                        (2, "b")]
    bare = SimpleNamespace(n_states=4, n_units=2)
    assert bank_states(bare) == [(0, "x0"), (1, "x0"), (0, "x1"), (1, "x1")]
    labelled = SimpleNamespace(n_states=2, state_labels=lambda: [(1, "w"), (0, "w")])
    assert bank_states(labelled) == [(1, "w"), (0, "w")]
    grp = SimpleNamespace(bank=bare, units=np.array([4, 7]), offset=10)
    model = SimpleNamespace(groups=[], governors=[], stabilizers=[grp], notes=["x"])
    assert bank_groups(model) == [("stabilizer", grp)]


def test_new_bank_family_is_kept_named_and_limit_checked():
    """A plant with a bank list the analysis does not know (Kundur's governors moved to a
    "stabilizers" list): the same states kept, named by the bank's STATE_ORDER, assigned
    to the same machines, their limits checked."""
    sim = Simulator(_scenario("kundur"))
    model = sim.model
    keep_ref, ref = _state_info(model, False)
    limits_ref = limit_margin(model, sim.x, sim.y)
    model.stabilizers, model.governors = model.governors, []
    keep, info = _state_info(model, False)
    assert np.array_equal(keep, keep_ref) and info.names == ref.names
    assert np.array_equal(info.machine, ref.machine)
    assert [k for k in info.kind if k == "stabilizer"] == ["stabilizer"] * 8
    assert info.names[info.kind.index("stabilizer")] == "TGOV1.P_v[1]"
    assert limit_margin(model, sim.x, sim.y) == limits_ref


@pytest.mark.parametrize(("name", "controller", "n_plant"), [
    ("kundur", "none", 52), ("kundur", "aec", None), ("npcc", "none", None)])
def test_eig_command_on_the_shipped_dyr_scenarios(tmp_path, capsys, name, controller,
                                                  n_plant):
    out = tmp_path / "eig"
    assert eig_cli.main([name, "--controller", controller, "--no-figures",
                         "--out", str(out)]) == 0
    doc = json.loads((out / "eig.json").read_text())
    assert doc["machine_model"] == "genrou"
    if n_plant is not None:
        assert doc["n_states"]["plant"] == n_plant
    assert doc["operating_point"]["exciter_limits"]["at_limit"] == 0
    assert doc["operating_point"]["max_abs_f"] < 1e-8
    osc = [md for md in doc["modes"] if md["kind"] == "oscillatory"]
    assert osc and osc[0]["top_participants"][0]["machine"] >= 1
    printed = capsys.readouterr().out
    assert "least-damped modes" in printed
    print(f"{name}/{controller}: {doc['n_states']}, least damped {osc[0]['freq_hz']:.4f} Hz "
          f"ζ {osc[0]['damping_ratio']:.4f}")
