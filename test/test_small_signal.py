"""Small-signal analysis (spm_sim.small_signal, aec_node.small_signal, spm_aec eig) on the
118-bus case.

Oracle here: the full nonlinear simulator. After a small perturbation of one state's initial
value (machine 5's speed, ε = 1e-3 rad/s, the network re-solved) the simulator's trajectory
must follow the linear model's prediction sample by sample; the linear model is discretized
with the simulator's own trapezoid steps and zero-order-held u (discretize(...,
"trapezoid")), so what is left is the nonlinearity (O(ε)) and the Newton tolerance.
The least-damped mode's coordinate w^T Δx(t) of the simulated trajectory decays at the
predicted rate and frequency. The ANDES and textbook oracles are in test_andes_eig.py and
test_small_signal_smib.py; tests named "self-consistency" compare the code with itself.
"""

from __future__ import annotations

import itertools
import json
import math
import re

import numpy as np
import pytest

from aec_node import small_signal as closed
from aec_node.settings import load_parameters_file
from spm_analysis import eig_cli
from spm_sim.paths import config_dir
from spm_sim.scenario import load_scenario
from spm_sim.simulator import Simulator
from spm_sim.small_signal import (
    MEASUREMENT_QUANTITIES,
    discretize,
    linearize,
    modal_analysis,
)

EPS = 1e-3  # rad/s on one machine's speed
MACHINE = 4  # 0-based: machine 5 (bus 10), the largest participant of the least-damped mode
T_END = 3.0
REL_TOL = 2e-3  # per state kind, relative to that kind's largest excursion
# the parameters file of the layout: u at the AVR junction has its own (scaled) outputs
PARAMS = {"avr_summing": config_dir() / "controllers_avr_summing.yaml"}
DEFAULT_PARAMS = config_dir() / "controllers.yaml"


def _scenario(machine_model: str, exciter_input: str, **extra):
    return load_scenario("s2_fault_bus1").with_(
        machine_model=machine_model, exciter_input=exciter_input, events=[], t_end=T_END,
        solver={"tol": 1e-12}, **extra)


def perturb(sim: Simulator, index: int, eps: float) -> None:
    """One state's initial value moved by eps, the network re-solved for it."""
    x = sim.x.copy()
    x[index] += eps
    sim.x = x
    sim.y = sim.solver.solve_algebraic(x, sim.y)


def _run_both(machine_model: str, exciter_input: str, kind: str):
    sc = _scenario(machine_model, exciter_input).with_(controllers={"default": kind})
    sim = Simulator(sc)
    ctrls = closed.build_controllers(sim, PARAMS.get(exciter_input, DEFAULT_PARAMS))
    return predicted_against_run(sim, linearize(sim), ctrls, sim.m + MACHINE, EPS)


def predicted_against_run(sim: Simulator, plant, ctrls, index: int, eps: float):
    """The closed loop's linear model, sampled as the simulator steps (trapezoid, u held),
    from x[index] kicked by eps, beside the nonlinear run of the same kick: (loop, got,
    want), each row the plant's kept states and the controllers' states off their start."""
    loop = closed.closed_loop(sim, plant, ctrls)
    step = loop.sampled("trapezoid", sim.scenario.substeps)
    x0 = sim.x.copy()
    xi0 = np.concatenate([closed.controller_state(c) for c in ctrls])
    perturb(sim, index, eps)
    z = np.concatenate([sim.x[plant.keep] - x0[plant.keep], np.zeros(len(xi0))])
    got, want = [], []
    while not sim.done:
        meas = sim.measurements()
        sim.advance(np.array([c.update(meas.local(j))[0] for j, c in enumerate(ctrls)]))
        z = step @ z
        xi = np.concatenate([closed.controller_state(c) for c in ctrls])
        got.append(np.concatenate([sim.x[plant.keep] - x0[plant.keep], xi - xi0]))
        want.append(z.copy())
    return loop, np.array(got), np.array(want)


@pytest.mark.parametrize("machine_model,exciter_input,kind", [
    ("classical", "none", "none"),
    ("two_axis", "avr_summing", "none"),
    ("two_axis", "avr_summing", "aec"),
    ("two_axis", "avr_summing", "rnc"),
    ("two_axis", "direct_efd", "rnc"),
    ("two_axis", "controller_es", "aec"),
])
def test_linear_model_predicts_the_nonlinear_simulator(machine_model, exciter_input, kind):
    loop, got, want = _run_both(machine_model, exciter_input, kind)
    kinds = np.array(loop.states.kind)
    report = []
    for k in sorted(set(kinds) - {"controller"}):
        sel = kinds == k
        amp = float(np.max(np.abs(got[:, sel])))
        err = float(np.max(np.abs(got[:, sel] - want[:, sel])))
        report.append(f"{k}: {err / amp:.1e} of {amp:.1e}")
        assert err <= REL_TOL * amp, (k, err, amp)
    # the response is not trivially small: the perturbed speed swings, others follow
    omega = kinds == "omega"
    assert np.max(np.abs(got[:, omega])) >= 0.9 * EPS
    assert np.count_nonzero(np.max(np.abs(got[:, omega]), axis=0) > 1e-3 * EPS) > 40
    if "controller" in kinds:
        # the AEC's estimates move only at second order (Ẽ_q Y is quadratic, scaled by the
        # adaptation gain γ): the linear model's zero block is right
        xi = got[:, kinds == "controller"]
        gain = max(load_parameters_file(PARAMS.get(exciter_input, DEFAULT_PARAMS)).aec.gains)
        assert np.max(np.abs(xi)) < 0.5 * gain * EPS**2
        assert not np.any(want[:, kinds == "controller"])
    print(f"{machine_model}/{exciter_input}/{kind}: " + "; ".join(report))


def test_least_damped_mode_decays_at_predicted_rate_and_frequency():
    sc = _scenario("two_axis", "avr_summing")
    sim = Simulator(sc)
    plant = linearize(sim)
    res = modal_analysis(plant.a, plant.states, plant.n_machines, plant.machine_buses)
    mode = res.oscillatory(electromechanical_only=True)[0]
    assert mode.top_participants[0]["machine"] == MACHINE + 1
    lam = mode.eigenvalue
    vals, vl = np.linalg.eig(plant.a.T)  # left eigenvectors: A^T w = λ w
    w = vl[:, int(np.argmin(np.abs(vals - lam)))]
    x0 = sim.x[plant.keep].copy()
    perturb(sim, sim.m + MACHINE, EPS)
    q = [w @ (sim.x[plant.keep] - x0)]
    while not sim.done:
        sim.advance()
        q.append(w @ (sim.x[plant.keep] - x0))
    q = np.array(q)
    # one trapezoid step multiplies the mode's coordinate by z = (1 + hλ/2)/(1 - hλ/2)
    z_fit = np.sum(q[1:] * np.conj(q[:-1])) / np.sum(np.abs(q[:-1]) ** 2)
    h = sc.h
    lam_fit = 2.0 / h * (z_fit - 1.0) / (z_fit + 1.0)
    f_fit, zeta_fit = lam_fit.imag / (2 * math.pi), -lam_fit.real / abs(lam_fit)
    print(f"least-damped mode: predicted {mode.freq_hz:.5f} Hz, ζ {mode.damping_ratio:.5f}; "
          f"simulator {f_fit:.5f} Hz, ζ {zeta_fit:.5f} (|Δf| {abs(f_fit - mode.freq_hz):.1e} "
          f"Hz, |Δζ| {abs(zeta_fit - mode.damping_ratio):.1e})")
    assert abs(f_fit - mode.freq_hz) < 1e-4
    assert abs(zeta_fit - mode.damping_ratio) < 1e-4
    # and the coordinate is one exponential: the fit explains the whole signal
    resid = q[1:] - z_fit * q[:-1]
    assert np.max(np.abs(resid)) < 1e-3 * np.max(np.abs(q))


def test_input_and_measurement_matrices_self_consistency():
    """Self-consistency: the analytic B, C, D against central differences of the model's
    residual (in u) and of the simulator's measurements (network re-solved)."""
    sim = Simulator(_scenario("two_axis", "avr_summing"))
    plant = linearize(sim)
    model = sim.model
    keep = plant.keep
    m = sim.m
    h = 1e-6
    for j in (0, MACHINE):  # a DC1C condenser and an AC4C generator
        u = np.zeros(m)
        u[j] = h
        model.u = u
        fp = model.residual(sim.x, sim.y)[0]
        model.u = -u
        fm = model.residual(sim.x, sim.y)[0]
        model.u = np.zeros(m)
        assert np.allclose(plant.b[:, j], ((fp - fm) / (2 * h))[keep], atol=1e-7)
    x0, y0 = sim.x.copy(), sim.y.copy()

    def meas_at(x: np.ndarray) -> np.ndarray:
        sim.x, sim.y = x, sim.solver.solve_algebraic(x, y0)
        ms = sim.measurements()
        return np.column_stack([getattr(ms, q) for q in MEASUREMENT_QUANTITIES]).ravel()

    for col in (0, m + MACHINE, 3 * m + MACHINE, plant.n - 1):
        k = keep[col]
        dx = np.zeros_like(x0)
        dx[k] = h
        num = (meas_at(x0 + dx) - meas_at(x0 - dx)) / (2 * h)
        assert np.allclose(plant.c[:, col], num, atol=1e-6), plant.states.names[col]
    sim.x, sim.y = x0, y0


def test_sampled_open_loop_is_the_continuous_one_self_consistency():
    """Self-consistency: without feedback the exact ZOH discretization's ln(z)/dt are the
    continuous eigenvalues."""
    sim = Simulator(_scenario("two_axis", "avr_summing"))
    plant = linearize(sim)
    cont = modal_analysis(plant.a, plant.states, plant.n_machines)
    phi, _ = discretize(plant.a, plant.b, 0.01)
    samp = modal_analysis(phi, plant.states, plant.n_machines, dt=0.01)
    for md in cont.modes:
        if md.kind != "zero":
            assert np.min(np.abs(samp.eigenvalues - md.eigenvalue)) < 1e-7 * max(
                1.0, abs(md.eigenvalue))


def test_sparse_shift_invert_finds_the_dense_modes_self_consistency():
    """Self-consistency: ARPACK shift-invert on the DAE Jacobian (A never formed) against the
    dense eig of A: same eigenvalues, same participation."""
    sim = Simulator(_scenario("two_axis", "avr_summing"))
    plant = linearize(sim)
    dense = modal_analysis(plant.a, plant.states, plant.n_machines, method="dense")
    sparse = modal_analysis(None, plant.states, plant.n_machines, method="sparse",
                            shift_invert=plant.shift_invert_system())
    em = [md for md in sparse.oscillatory(True)]
    assert len(em) >= 20
    for md in em:
        k = int(np.argmin([abs(d.eigenvalue - md.eigenvalue) for d in dense.modes]))
        ref = dense.modes[k]
        assert abs(ref.eigenvalue - md.eigenvalue) < 1e-8 * abs(ref.eigenvalue)
        assert np.allclose(ref.machine_participation, md.machine_participation, atol=1e-6)
    # the least-damped electromechanical modes are among those found
    found = [md.eigenvalue for md in em]
    for ref in dense.oscillatory(True)[:10]:
        assert np.min(np.abs(np.array(found) - ref.eigenvalue)) < 1e-8 * abs(ref.eigenvalue)


def test_linearization_refuses_a_point_with_an_exciter_at_its_limit():
    # bolted fault at bus 1 from 0.2 s, every unit on its IEEE exciter
    sim = Simulator(load_scenario("s2_fault_bus1").with_(exciter_input="avr_summing"))
    while sim.t < 0.3 - 1e-9:
        sim.advance()
    with pytest.raises(ValueError, match="non-windup limit"):
        linearize(sim)


def test_equilibrium_has_every_exciter_inside_its_limits():
    sim = Simulator(load_scenario("s2_fault_bus1").with_(exciter_input="avr_summing"))
    plant = linearize(sim)
    assert plant.limits.n_limited > 0 and plant.limits.n_at_limit == 0
    assert plant.limits.min_margin > 0.5  # DC1C V_R0 = 0 with V_RMIN = -0.9: the closest
    assert plant.max_f < 1e-10


def test_eig_command_writes_json_csv_and_figures(tmp_path, capsys):
    out = tmp_path / "eig"
    rc = eig_cli.main(["s2_fault_bus1", "--machine-model", "two_axis", "--controller", "none",
                       "--out", str(out)])
    assert rc == 0
    doc = json.loads((out / "eig.json").read_text())
    assert doc["n_states"] == {"plant": 359, "controller": 0, "total": 359}
    assert len(doc["eigenvalues"]) == 359 and all(len(e) == 2 for e in doc["eigenvalues"])
    modes = doc["modes"]
    osc = [md for md in modes if md["kind"] == "oscillatory"]
    assert all(a["damping_ratio"] <= b["damping_ratio"] for a, b in itertools.pairwise(osc))
    first = osc[0]
    assert {"freq_hz", "damping_ratio", "top_participants", "mode_shape"} <= set(first)
    assert first["top_participants"][0]["machine"] >= 1
    assert len(doc["sampled"]["z"]) == 359 and doc["sampled"]["max_abs_z"] < 1.0
    assert doc["operating_point"]["exciter_limits"]["at_limit"] == 0
    for name in ("modes.csv", "eigenvalues.csv", "participation.csv", "mode_shapes.csv",
                 "s_plane.png", "participation.png", "mode_shapes.png"):
        assert (out / name).stat().st_size > 100, name
    printed = capsys.readouterr().out
    assert "least-damped modes" in printed and f"{first['freq_hz']:8.4f}" in printed
    assert "UNSTABLE" not in printed


def test_eig_command_sparse_path(tmp_path, capsys):
    """--method sparse: the plant linearized without its dense A, shift-invert only."""
    out = tmp_path / "eig"
    assert eig_cli.main(["s2_fault_bus1", "--machine-model", "classical", "--controller",
                         "none", "--method", "sparse", "--no-figures", "--out", str(out)]) == 0
    doc = json.loads((out / "eig.json").read_text())
    assert doc["method"] == "sparse" and "sampled" not in doc
    em = [md for md in doc["modes"] if md["electromechanical"]]
    assert len(em) >= 10
    assert em[0]["freq_hz"] == pytest.approx(2.3635, abs=1e-4)  # as dense (and ANDES)
    assert em[0]["damping_ratio"] == pytest.approx(0.01031, abs=1e-5)


@pytest.mark.parametrize("argv,message", [
    (["no_such_scenario"], "no such scenario"),
    (["s2_fault_bus1", "--at", "99"], "--at 99"),
    (["s2_fault_bus1", "--at", "0.3", "--exciter-input", "avr_summing"], "non-windup limit"),
    (["s2_fault_bus1", "--method", "sparse", "--controller", "aec"], "shift-invert"),
])
def test_eig_command_rejects_bad_input_clearly(tmp_path, caplog, argv, message):
    assert eig_cli.main([*argv, "--out", str(tmp_path / "o"), "--no-figures"]) == 2
    assert message in caplog.text
    assert not (tmp_path / "o" / "eig.json").exists()


def _max_real_part(sc, params) -> float:
    sim = Simulator(sc)
    loop = closed.closed_loop(sim, linearize(sim), closed.build_controllers(sim, params))
    modes = closed.analyze(loop, sampled=False).continuous.modes
    return max(m.eigenvalue.real for m in modes if m.kind != "zero")


@pytest.mark.parametrize("exciter_input,kind", [
    ("controller_es", "aec"), ("controller_es", "rnc"), ("avr_summing", "aec"),
    ("avr_summing", "rnc")])
def test_shipped_settings_are_stable_at_the_equilibrium(exciter_input, kind):
    """Each reading's parameters file gives a closed loop without unstable modes (the
    RNC's k_delta and the AEC's ϑ2 start were chosen so: docs/small_signal.md)."""
    sc = load_scenario("s2_fault_bus1").with_(exciter_input=exciter_input,
                                              controllers={"default": kind})
    assert _max_real_part(sc, PARAMS.get(exciter_input, DEFAULT_PARAMS)) < -1e-3


def test_aec_with_theta2_at_its_nominal_value_is_unstable_at_the_equilibrium(tmp_path):
    """The finding behind nominal_scale: with the gains chosen on S2 (c1 = 5), ϑ̂2(0) = ϑ2*
    (Assumption 1's term) gives real modes in the right half-plane (+1.44 1/s on S2 when this
    was written). The shipped c1 = 20 happens to hold them (docs/controllers.md)."""
    text = DEFAULT_PARAMS.read_text()
    old = "nominal_scale: [1.0, 0.0, 1.0, 1.0, 1.0]"
    assert old in text
    text = re.sub(r"(\n\s+c1:) [0-9.]+", r"\1 5.0", text, count=1)
    params = tmp_path / "theta2_nominal.yaml"
    params.write_text(text.replace(old, "nominal_scale: [1.0, 1.0, 1.0, 1.0, 1.0]"))
    assert load_parameters_file(params).aec.c1 == 5.0
    sc = load_scenario("s2_fault_bus1").with_(exciter_input="controller_es",
                                              controllers={"default": "aec"})
    assert _max_real_part(sc, params) > 0.5


def test_a_unit_that_keeps_its_exciter_takes_u_through_the_exciter_alone():
    """exciter_input controller_es: a unit whose controller acts beside its IEEE exciter
    (kind none here; a PSS-like plug-in kind too) has u at the exciter's summing junction,
    not also as E_fd0 + u (the simulator overwrites E_fd of a unit with a bank); a unit whose
    controller replaces the exciter has u on E'_q directly."""
    sc = load_scenario("s2_fault_bus1").with_(exciter_input="controller_es")
    sim = Simulator(sc.with_controller_kinds(["none"] + ["aec"] * 53))
    plant = linearize(sim)
    kept = {n: v for n, v in zip(plant.states.names, plant.b[:, 0], strict=True) if v != 0}
    replaced = {n: v for n, v in zip(plant.states.names, plant.b[:, 1], strict=True) if v != 0}
    assert list(kept) == ["DC1C.V_R[1]"]
    assert list(replaced) == ["eq_p[2]"]
