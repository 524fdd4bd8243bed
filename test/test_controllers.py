"""Controller library (aec_node): the AEC of eq. (17), the RNC baseline, 'none', the E'_q
sources, the input guard and the settings. Oracles: eq. (1) and eq. (17) evaluated by hand,
the pole-placement characteristic polynomial, Lemma 1 of the paper.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from aec_node.aec import KAPPA, aec_terms, alpha_d, nominal_theta_star
from aec_node.base import (
    LocalMachineParams,
    guard_violation,
    rejection_reason,
    within_guard,
)
from aec_node.controllers import make_controller
from aec_node.estimators import dq_currents, dq_voltages, solve_transient_voltages
from aec_node.rnc import pole_placement_gains
from aec_node.settings import (
    ControllerSettings,
    flatten_settings,
    load_parameters_file,
    settings_from_dict,
)
from spm_sim.interface import STATUS_HELD, STATUS_NOT_READY, STATUS_OK, STATUS_ZERO
from spm_sim.measurement import LocalMeasurement
from spm_sim.units import OMEGA_S

ROOT = Path(__file__).resolve().parents[1]
DT = 0.01

# F16 steam unit of Anderson & Fouad App. D (Power System Control and Stability), 512 MVA,
# converted to the 100 MVA system base (impedances x100/512, H x512/100).
SCALE = 100.0 / 512.0
PARAMS = LocalMachineParams(x_d=1.70 * SCALE, x_q=1.65 * SCALE, x_d_p=0.27 * SCALE,
                            x_q_p=0.47 * SCALE, T_d0_p=3.8, T_q0_p=0.48, H=2.63 / SCALE, D=2.0)


def pe_qe(e_d: float, e_q: float, v_t: float, delta_rel: float, p: LocalMachineParams
          ) -> tuple[float, float]:
    """Eq. (1) of the paper with the corrected x'_dq/(x'_d x'_q) coefficient
    (docs/paper-reading.md)."""
    v_d, v_q = -v_t * math.sin(delta_rel), v_t * math.cos(delta_rel)
    xd, xq = p.x_d_p, p.x_q_p
    pe = e_d * v_q / xq - e_q * v_d / xd - (xd - xq) / (xd * xq) * v_d * v_q
    qe = e_d * v_d / xq + e_q * v_q / xd - v_d ** 2 / xq - v_q ** 2 / xd
    return pe, qe


def measurement(step: int, e_d: float = 0.35, e_q: float = 1.10, v_t: float = 1.02,
                delta_rel: float = 0.6, omega: float = 0.0, p: LocalMachineParams = PARAMS,
                **override: float) -> LocalMeasurement:
    """A measurement consistent with eq. (1) (P_e, Q_e from E'_d, E'_q, V_t, δ̃)."""
    pe, qe = pe_qe(e_d, e_q, v_t, delta_rel, p)
    values = {"v_t": v_t, "delta_rel": delta_rel, "omega": omega, "p_e": pe, "q_e": qe,
              "e_q_prime": e_q, "e_fd": 2.0}
    values.update(override)
    return LocalMeasurement(machine_index=1, bus=10, step=step, t=step * DT, **values)


def started(kind: str, settings: dict | None = None, p: LocalMachineParams = PARAMS):
    ctrl = make_controller(kind, p, settings or {}, DT)
    ctrl.capture_equilibrium(measurement(0))
    return ctrl


# --- E'_q sources --------------------------------------------------------------------------
@pytest.mark.parametrize("e_d,e_q,v_t,delta", [(0.35, 1.1, 1.02, 0.6), (-0.2, 0.8, 0.95, -0.3),
                                               (0.0, 1.4, 1.05, 1.2), (0.5, 0.3, 0.4, 0.1)])
def test_algebraic_source_inverts_eq1(e_d, e_q, v_t, delta):
    pe, qe = pe_qe(e_d, e_q, v_t, delta, PARAMS)
    v_d, v_q = dq_voltages(v_t, delta)
    got_d, got_q = solve_transient_voltages(pe, qe, v_d, v_q, PARAMS.x_d_p, PARAMS.x_q_p)
    assert got_q == pytest.approx(e_q, abs=1e-12)
    assert got_d == pytest.approx(e_d, abs=1e-12)
    # the stator equations of the paper's axes: V_q = E'_q + x'_d I_d, V_d = E'_d - x'_q I_q
    i_d, i_q = dq_currents(pe, qe, v_d, v_q)
    assert v_q == pytest.approx(e_q + PARAMS.x_d_p * i_d, abs=1e-12)
    assert v_d == pytest.approx(e_d - PARAMS.x_q_p * i_q, abs=1e-12)


def test_algebraic_source_in_the_controller_reproduces_the_plant_e_q():
    ctrl = started("aec", {"estimator": {"source": "algebraic"}})
    ctrl.update(measurement(1, e_q=1.13, e_q_prime=99.0 / 100))  # plant's field ignored
    assert ctrl.diagnostics()["e_q_prime_used"] == pytest.approx(1.13, abs=1e-12)
    assert ctrl.diagnostics()["e_q_tilde"] == pytest.approx(0.03, abs=1e-12)


def test_alpha_d_satisfies_remark1():
    """E'_q/x'_d = S_d cos α_d (Remark 1) for the α_d of the nomenclature."""
    m = measurement(0)
    a = alpha_d(m.v_t, m.delta_rel, m.p_e, m.q_e, PARAMS.x_d_p)
    psi_p, psi_d = m.p_e / m.v_t, m.q_e / m.v_t + m.v_t / PARAMS.x_d_p
    assert m.e_q_prime / PARAMS.x_d_p == pytest.approx(math.hypot(psi_p, psi_d) * math.cos(a))


# --- AEC --------------------------------------------------------------------------------
@pytest.mark.parametrize("init", ["zero", "nominal"])
def test_aec_at_equilibrium_gives_zero_and_keeps_estimates(init):
    ctrl = started("aec", {"aec": {"initial_estimates": init}})
    before = list(ctrl.diagnostics()["estimates"])
    for k in range(1, 200):
        u, status = ctrl.update(measurement(k))
        assert (u, status) == (0.0, STATUS_OK)
    assert ctrl.diagnostics()["estimates"] == before


def test_aec_first_sample_after_e_q_step_is_minus_c1_e_q_tilde():
    c1 = 2.0
    ctrl = started("aec", {"aec": {"c1": c1}})
    u, status = ctrl.update(measurement(1, e_q=1.15, e_q_prime=1.15))
    assert status == STATUS_OK
    # only E'_q moved: Ṽ_c = Ṽ'_s = ω = 0 and ϑ̂ = 0, so u = -c1 Ẽ_q exactly
    assert u == pytest.approx(-c1 * 0.05, abs=1e-15)
    assert u < 0.0  # opposes the deviation


def test_aec_matches_eq17_by_hand_with_given_estimates():
    theta0 = (0.7, 1.3, 2.1, 0.4, 0.9)
    mu1, mu2, c1 = 0.2, 0.3, 1.5
    ctrl = started("aec", {"aec": {"initial_estimates": "given", "theta0": list(theta0),
                                   "mu1": mu1, "mu2": mu2, "c1": c1, "u_max": 0.0}})
    m0 = measurement(0)
    m = measurement(1, e_q=1.12, v_t=0.97, delta_rel=0.7, omega=0.8)
    u, _ = ctrl.update(m)
    # eq. (17) written out independently of aec_terms
    ta = math.tan(alpha_d(m0.v_t, m0.delta_rel, m0.p_e, m0.q_e, PARAMS.x_d_p))
    vd0, vq0 = -m0.v_t * math.sin(m0.delta_rel), m0.v_t * math.cos(m0.delta_rel)
    vd, vq = -m.v_t * math.sin(m.delta_rel), m.v_t * math.cos(m.delta_rel)
    eqt = m.e_q_prime - m0.e_q_prime
    phi1 = math.cos(m.delta_rel) + math.sin(m.delta_rel) * ta
    phi2 = math.sin(m.delta_rel) - math.cos(m.delta_rel) * ta
    phi3 = vd + vq * ta
    phi4 = phi1 * math.tanh(eqt * phi1 / mu1)
    phi5 = m.v_t * phi2 * math.tanh(eqt * m.v_t * phi2 / mu2)
    y = [vq - vq0, (vd0 - vd) * ta, m.omega * phi3, phi4, phi5]
    expected = -(sum(t * yk for t, yk in zip(theta0, y, strict=True)) + c1 * eqt)
    assert u == pytest.approx(expected, rel=1e-12)
    # sampled-data rule: ϑ̂_{k+1} = ϑ̂_k + dt Ẽ_q Y_k (gains 1)
    got = ctrl.diagnostics()["estimates"]
    assert got == pytest.approx([t + DT * eqt * yk for t, yk in zip(theta0, y, strict=True)],
                                rel=1e-12)


def test_aec_adaptation_grows_the_opposing_action_under_a_held_deviation():
    ctrl = started("aec", {"aec": {"u_max": 0.0}})
    u1, _ = ctrl.update(measurement(1, e_q=1.15))
    u2, _ = ctrl.update(measurement(2, e_q=1.15))
    th = ctrl.diagnostics()["estimates"]
    assert th[3] > 0.0 and th[4] >= 0.0  # Ẽ_q φ4 = |Ẽ_q φ1| tanh(...) >= 0
    assert u2 < u1 < 0.0


def test_aec_design_identity_cancels_the_cross_terms():
    """p Ẽ_q u + p ϑ̂·Ẽ_q Y = -p c1 Ẽ_q² (the step from (16) to (18)), for any ϑ̂."""
    ctrl = started("aec", {"aec": {"initial_estimates": "given", "u_max": 0.0,
                                   "theta0": [1.0, -2.0, 0.5, 0.3, 0.2]}})
    theta = np.array(ctrl.diagnostics()["estimates"])
    u, _ = ctrl.update(measurement(1, e_q=1.08, v_t=0.99, delta_rel=0.65, omega=0.4))
    d = ctrl.diagnostics()
    lhs = d["e_q_tilde"] * u + float(theta @ np.array(d["regressor"])) * d["e_q_tilde"]
    assert lhs == pytest.approx(-1.0 * d["e_q_tilde"] ** 2, rel=1e-12)


@pytest.mark.parametrize("zeta", [-0.3, -0.01, 0.0, 0.004, 0.05, 2.0])
def test_lemma1_residuals_are_within_kappa_mu(zeta):
    ctrl = started("aec", {"aec": {"mu1": 0.05, "mu2": 0.05}})
    ctrl.update(measurement(1, e_q=1.1 + zeta, delta_rel=0.63, v_t=1.0))
    d = ctrl.diagnostics()
    for r, bound in zip(d["lemma1_residuals"], d["lemma1_bounds"], strict=True):
        assert -1e-15 <= r <= bound + 1e-15
    assert d["lemma1_bounds"][0] == pytest.approx(KAPPA * 0.05)


def test_aec_output_limit():
    ctrl = started("aec", {"aec": {"u_max": 0.1, "c1": 5.0}})
    u, status = ctrl.update(measurement(1, e_q=1.3))
    assert (u, status) == (-0.1, STATUS_OK)
    assert ctrl.diagnostics()["u_unlimited"] == pytest.approx(-1.0)
    u, _ = ctrl.update(measurement(2, e_q=0.9))
    assert u == 0.1


@pytest.mark.parametrize("params", [PARAMS, replace(PARAMS, x_q_p=PARAMS.x_q * 1.01),
                                    replace(PARAMS, H=math.nan, T_d0_p=math.nan)])
def test_lyapunov_terms_are_the_nomenclatures_formulas(params):
    """W = H ω²/ω_s + x_d/(2 x'_d x''_d) Ẽ_q² + (p/2) Σ (ϑ̂ - ϑ*)² and Ξ' = D ω²/ω_s
    + p (x_d/x'_d + c1) Ẽ_q² + x_q²/(T'_q0 x'_q² (x_q - x'_q)) Ẽ'_d² (that term only with
    x_q > x'_q), written out here from the nomenclature; NaN where a parameter is not given."""
    c1 = 5.0
    ctrl = started("aec", {"aec": {"c1": c1}}, p=params)
    omega = 0.7
    ctrl.update(measurement(1, e_d=0.31, e_q=1.13, omega=omega, p=params))
    ctrl.update(measurement(2, e_d=0.29, e_q=1.16, omega=omega, p=params))
    d = ctrl.diagnostics()
    e_q, e_d = d["e_q_tilde"], 0.29 - 0.35
    x_d, x_dp, x_d2 = params.x_d, params.x_d_p, params.x_d - params.x_d_p
    pc = x_d / (params.T_d0_p * x_dp * x_d2)
    theta_star = [x_d2 / x_dp, params.x_q * params.T_d0_p * x_d2
                  / (x_d * params.T_q0_p * params.x_q_p), params.T_d0_p * x_d2 / x_d, 0.0, 0.0]
    w_theta = pc / 2 * sum((a - b) ** 2 for a, b in zip(d["estimates"], theta_star,
                                                         strict=True))
    xi = params.D * omega ** 2 / OMEGA_S + pc * (x_d / x_dp + c1) * e_q ** 2
    if params.x_q > params.x_q_p:
        xi += params.x_q ** 2 / (params.T_q0_p * params.x_q_p ** 2
                                 * (params.x_q - params.x_q_p)) * e_d ** 2
    expected = {"w_kinetic": params.H * omega ** 2 / OMEGA_S,
                "w_e_q": x_d / (2 * x_dp * x_d2) * e_q ** 2, "w_theta": w_theta,
                "xi_prime": xi}
    if not math.isfinite(params.T_d0_p):
        expected.update(w_e_q=math.nan, w_theta=math.nan, xi_prime=math.nan)
    for name, value in expected.items():
        assert d[name] == pytest.approx(value, rel=1e-12, nan_ok=True), name
    assert d["lyapunov_w"] == pytest.approx(
        expected["w_kinetic"] + expected["w_e_q"] + expected["w_theta"], rel=1e-12,
        nan_ok=True)


def test_nominal_estimates_are_the_rederived_theta_star():
    p = PARAMS
    x2 = p.x_d - p.x_d_p
    assert list(nominal_theta_star(p)) == pytest.approx(
        [x2 / p.x_d_p, p.x_q * p.T_d0_p * x2 / (p.x_d * p.T_q0_p * p.x_q_p),
         p.T_d0_p * x2 / p.x_d, 0.0, 0.0])
    ctrl = started("aec", {"aec": {"initial_estimates": "nominal"}})
    assert ctrl.diagnostics()["estimates"] == pytest.approx(list(nominal_theta_star(p)))
    scaled = started("aec", {"aec": {"initial_estimates": "nominal",
                                     "nominal_scale": [1.0, 0.0, 0.5, 1.0, 1.0]}})
    star = nominal_theta_star(p)
    assert scaled.diagnostics()["estimates"] == pytest.approx(
        [star[0], 0.0, 0.5 * star[2], 0.0, 0.0])


def test_aec_projection_and_leakage_bound_the_estimates():
    ctrl = started("aec", {"aec": {"gains": [1e4] * 5, "projection_radius": 0.5}})
    for k in range(1, 300):
        ctrl.update(measurement(k, e_q=1.2, delta_rel=0.6 + 0.1 * math.sin(k / 10)))
    assert np.linalg.norm(ctrl.diagnostics()["estimates"]) <= 0.5 + 1e-12
    leaky = started("aec", {"aec": {"gains": [0.0] * 5, "leakage": 2.0,
                                    "initial_estimates": "given", "theta0": [1, 1, 1, 1, 1]}})
    leaky.theta_hat = np.full(5, 3.0)  # displaced estimates relax back to ϑ̂(0)
    for k in range(1, 400):
        leaky.update(measurement(k))
    assert leaky.diagnostics()["estimates"] == pytest.approx([1.0] * 5, abs=1e-3)


# --- bad input ------------------------------------------------------------------------------
BAD = [{"v_t": math.nan}, {"omega": math.inf}, {"p_e": -math.inf}, {"e_q_prime": math.nan},
       {"v_t": 0.0}, {"v_t": 2.5}, {"omega": 500.0}, {"q_e": 1e4}, {"delta_rel": 4.0}]


@pytest.mark.parametrize("kind", ["aec", "rnc", "none"])
@pytest.mark.parametrize("bad", BAD)
def test_bad_input_holds_output_and_leaves_state(kind, bad):
    ctrl = started(kind)
    u_good, _ = ctrl.update(measurement(1, e_q=1.13, omega=0.3))
    state = (list(ctrl.diagnostics()["estimates"]), getattr(ctrl, "equilibrium", None))
    u, status = ctrl.update(measurement(2, **bad))
    assert (u, status) == (u_good, STATUS_HELD)
    assert ctrl.rejected_inputs == 1
    assert (list(ctrl.diagnostics()["estimates"]), ctrl.equilibrium) == state
    # and the next good sample continues exactly as if the bad one never came
    twin = started(kind)
    twin.update(measurement(1, e_q=1.13, omega=0.3))
    assert ctrl.update(measurement(3, e_q=1.12)) == twin.update(measurement(3, e_q=1.12))


@pytest.mark.parametrize("limits", [{}, {"v_t_max": math.inf, "omega_max": math.inf,
                                         "power_max": math.inf, "e_q_prime_max": math.inf}])
def test_the_guards_fast_check_agrees_with_its_checks_in_words(limits):
    """Self-consistency: the controllers' verdict (rejection_reason: the fast check, then the
    checks in words) is that of the checks in words alone, and the fast check passes nothing
    they reject: values at and beyond each limit, infinities, NaN, finite values whose sum
    overflows (the fast check leaves those to the checks in words); also with infinite limits."""
    guard = settings_from_dict({"guard": limits}).guard
    rng = np.random.default_rng(3)
    special = [0.0, -0.0, 1e-300, 1e308, -1e308, math.inf, -math.inf, math.nan,
               guard.v_t_max, guard.omega_max, guard.power_max, guard.e_q_prime_max,
               guard.delta_rel_max, math.nextafter(guard.delta_rel_max, math.inf)]
    passed = 0
    for _ in range(4000):
        values = [float(rng.choice(special)) if rng.random() < 0.15 else
                  float(rng.normal(0.5, 1.5)) for _ in LocalMeasurement.QUANTITIES]
        m = LocalMeasurement(1, 1, 0, 0.0, *values)
        reason = guard_violation(m, guard)
        assert rejection_reason(m, guard) == reason, m
        assert reason is None or not within_guard(m, guard), m
        passed += within_guard(m, guard)
    assert 100 < passed < 3900  # both sides of the guard were exercised


@pytest.mark.parametrize("kind", ["aec", "rnc"])
def test_bad_input_gives_zero_when_configured(kind):
    ctrl = started(kind, {"guard": {"on_reject": "zero"}})
    ctrl.update(measurement(1, e_q=1.13, omega=0.3))
    assert ctrl.update(measurement(2, v_t=math.nan)) == (0.0, STATUS_ZERO)
    assert ctrl.rejected_inputs == 1


def test_algebraic_source_rejects_a_zero_terminal_voltage_sample():
    ctrl = started("aec", {"estimator": {"source": "algebraic"}})
    u1, _ = ctrl.update(measurement(1, e_q=1.13))
    u, status = ctrl.update(measurement(2, v_t=1e-5, p_e=0.0, q_e=0.0))
    assert (u, status) == (u1, STATUS_HELD)


@pytest.mark.parametrize("kind", ["aec", "rnc"])
def test_a_bolted_fault_at_the_own_terminal_holds_u(kind):
    """The plant's E'_q source at V_t <= v_t_min gives no I_d, I_q: the RNC's law is undefined
    there; the sample is rejected (u held), never a NaN command."""
    ctrl = started(kind)
    u1, _ = ctrl.update(measurement(1, e_q=1.13))
    u, status = ctrl.update(measurement(2, v_t=1e-5, p_e=0.0, q_e=0.0))
    assert math.isfinite(u) and status in (STATUS_HELD, STATUS_OK)
    if kind == "rnc":
        assert (u, status) == (u1, STATUS_HELD)


def test_not_ready_without_equilibrium_and_first_sample_capture():
    ctrl = make_controller("aec", PARAMS, {"equilibrium": {"source": "explicit"}}, DT)
    assert ctrl.update(measurement(0, e_q=1.2)) == (0.0, STATUS_NOT_READY)
    ctrl.capture_equilibrium(measurement(1))
    assert ctrl.update(measurement(2))[1] == STATUS_OK
    auto = make_controller("aec", PARAMS, {}, DT)
    assert auto.update(measurement(0, e_q=1.2)) == (0.0, STATUS_OK)  # captured: Ẽ_q = 0
    assert auto.equilibrium.e_q_prime == 1.2


def test_given_equilibrium_equals_captured():
    m0 = measurement(0)
    given = make_controller("aec", PARAMS, {"equilibrium": {
        "source": "given", "v_t": m0.v_t, "delta_rel": m0.delta_rel, "p_e": m0.p_e,
        "q_e": m0.q_e, "e_q_prime": m0.e_q_prime}}, DT)
    captured = started("aec")
    for k in range(1, 20):
        m = measurement(k, e_q=1.1 + 0.01 * math.sin(k), omega=0.1 * math.cos(k))
        assert given.update(m) == captured.update(m)


def test_capture_rejects_an_unusable_measurement():
    ctrl = make_controller("aec", PARAMS, {}, DT)
    with pytest.raises(ValueError, match="unusable"):
        ctrl.capture_equilibrium(measurement(0, v_t=math.nan))


@pytest.mark.parametrize("kind", ["aec", "rnc", "none"])
def test_repeated_step_is_answered_from_cache(kind):
    ctrl = started(kind)
    first = ctrl.update(measurement(1, e_q=1.15, omega=0.2))
    state = list(ctrl.diagnostics()["estimates"])
    again = ctrl.update(measurement(1, e_q=1.3, omega=-0.5))  # same step: not re-evaluated
    assert again == first
    assert list(ctrl.diagnostics()["estimates"]) == state


@pytest.mark.parametrize("kind", ["aec", "rnc", "none"])
def test_a_sample_older_than_the_last_answered_is_stale(kind):
    ctrl = started(kind)
    ctrl.update(measurement(1, e_q=1.15, omega=0.2))
    ctrl.update(measurement(2, e_q=1.16, omega=0.1))
    assert ctrl.is_stale(1) and ctrl.is_stale(0)
    assert not ctrl.is_stale(2) and not ctrl.is_stale(3)  # a repeat, the next one
    assert not make_controller(kind, PARAMS, {}, DT).is_stale(0)  # nothing answered yet


@pytest.mark.parametrize("kind", ["aec", "rnc", "none"])
def test_determinism(kind):
    rng = np.random.default_rng(7)
    seq = [measurement(k, e_q=1.1 + 0.05 * rng.standard_normal(), omega=rng.standard_normal(),
                       delta_rel=0.6 + 0.1 * rng.standard_normal()) for k in range(1, 300)]
    runs = []
    for _ in range(2):
        ctrl = started(kind, {"estimator": {"source": "algebraic"}})
        runs.append([ctrl.update(m) for m in seq] + [ctrl.diagnostics()["estimates"]])
    assert runs[0] == runs[1]  # bit-identical (== on floats)


def test_none_is_always_zero():
    ctrl = make_controller("none", LocalMachineParams(), {}, DT)
    for k, m in enumerate([measurement(0), measurement(1, e_q=1.4, omega=3.0)]):
        assert ctrl.update(m) == (0.0, STATUS_OK), k
    assert ctrl.kind == "none"


# --- RNC --------------------------------------------------------------------------------
def test_rnc_zero_at_equilibrium_and_signs():
    ctrl = started("rnc", {"rnc": {"u_max": 0.0}})
    for k in range(1, 50):
        assert ctrl.update(measurement(k)) == (0.0, STATUS_OK)
    # rotor speeding up: more field (more P_e) brakes it
    u_fast, _ = ctrl.update(measurement(60, omega=0.5))
    assert u_fast > 0.0
    # electrical power above the mechanical: less field (same δ̃, V_t; larger E'_q -> P_e up,
    # and E_q up: the DFL's -ΔP_e (1 + k_P)/I_q term dominates)
    m = measurement(61, e_q=1.15)
    u_p, _ = ctrl.update(m)
    assert m.p_e > measurement(0).p_e and u_p < 0.0


def test_rnc_gains_place_the_poles():
    ctrl = started("rnc")
    s = ctrl.settings.rnc
    p = PARAMS
    a, b = p.D / (2 * p.H), OMEGA_S / (2 * p.H)
    # linearized design model: dω/dt = -a ω - b ΔP_e, T'_d0 dΔP_e/dt = k_ω ω - (1 + k_P) ΔP_e
    A = np.array([[-a, -b], [ctrl.k_omega / p.T_d0_p, -(1 + ctrl.k_p) / p.T_d0_p]])
    got = np.sort_complex(np.linalg.eigvals(A))
    want = np.sort_complex(np.roots([1.0, 2 * s.zeta * s.omega_n, s.omega_n ** 2]))
    assert got == pytest.approx(want)
    assert pole_placement_gains(p, s) == (ctrl.k_omega, ctrl.k_p)


def test_rnc_floors_i_q_for_a_condenser():
    cond = LocalMachineParams(x_d=2.4 * 100 / 60, x_q=1.18 * 100 / 60, x_d_p=0.385 * 100 / 60,
                              x_q_p=1.18 * 100 / 60, T_d0_p=12.35, T_q0_p=0.5,
                              H=1.01 * 0.6, D=0.0)
    m0 = measurement(0, e_d=0.0, e_q=1.2, delta_rel=0.0, p=cond)  # P_e = 0: I_q = 0
    ctrl = make_controller("rnc", cond, {"rnc": {"u_max": 0.0}}, DT)
    ctrl.capture_equilibrium(m0)
    u, status = ctrl.update(measurement(1, e_d=0.0, e_q=1.2, delta_rel=0.0, omega=0.1, p=cond))
    assert status == STATUS_OK and math.isfinite(u)
    assert ctrl.diagnostics()["passive"] and u == 0.0


# --- parameters and settings ----------------------------------------------------------------
def test_params_from_dict_and_object():
    d = PARAMS.to_dict()
    assert LocalMachineParams.from_dict(d) == PARAMS
    with pytest.raises(ValueError, match="unknown"):
        LocalMachineParams.from_dict({**d, "x_dd": 1.0})
    assert LocalMachineParams.from_dict({**d, "bus": 3}, ignore_unknown=True) == PARAMS
    with pytest.raises(ValueError, match="x_d_p"):
        make_controller("aec", LocalMachineParams(), {}, DT)
    with pytest.raises(ValueError, match="T_d0_p"):
        make_controller("rnc", LocalMachineParams(x_d=1, x_d_p=0.3, H=3), {}, DT)
    assert PARAMS.scaled({"x_d_p": 1.3}).x_d_p == pytest.approx(1.3 * PARAMS.x_d_p)


def test_settings_nested_dotted_flat_round_trip():
    a = settings_from_dict({"aec": {"c1": 2.5}, "guard.on_reject": "zero"})
    b = settings_from_dict({"aec.c1": 2.5, "guard": {"on_reject": "zero"}})
    assert a == b and a.aec.c1 == 2.5 and a.guard.on_reject == "zero"
    assert settings_from_dict(flatten_settings(a)) == a
    with pytest.raises(ValueError, match="unknown"):
        settings_from_dict({"aec": {"c_1": 1.0}})
    with pytest.raises(ValueError, match="c1"):
        settings_from_dict({"aec.c1": -1.0})
    with pytest.raises(ValueError, match="kind"):
        settings_from_dict({"kind": "pss"})


def test_parameters_file_loads_and_is_complete():
    path = ROOT / "config" / "controllers.yaml"
    s = load_parameters_file(path)
    assert isinstance(s, ControllerSettings) and s.kind in ("aec", "rnc", "none")
    import yaml
    params = yaml.safe_load(path.read_text())["/**"]["ros__parameters"]
    # every tunable of the paper's runs is written out (nothing silently defaulted)
    flat = {f"{g}.{k}" for g, group in params.items() if isinstance(group, dict) for k in group}
    assert {k for k in flatten_settings() if "." in k} <= flat


def test_aec_terms_regressor_order():
    t = aec_terms(1.0, 0.5, 2.0, 1.1, -0.4, 0.9, 1.0, 0.2, 0.1, 0.1)
    assert t.regressor[2] == pytest.approx(2.0 * t.phi[2])
    assert t.regressor[3] == pytest.approx(t.phi[3]) and t.regressor[4] == pytest.approx(t.phi[4])


def test_rnc_output_gain_scales_the_e_f_offset():
    base = started("rnc", {"rnc": {"u_max": 0.0}})
    scaled = started("rnc", {"rnc": {"u_max": 0.0, "output_gain": 0.05}})
    m = measurement(1, e_q=1.12, omega=0.3)
    u1, _ = base.update(m)
    u2, _ = scaled.update(m)
    assert u2 == pytest.approx(0.05 * u1, rel=1e-12)
    assert scaled.diagnostics()["e_f_offset"] == pytest.approx(u1, rel=1e-12)
