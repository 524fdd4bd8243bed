"""The paper's adaptive excitation controller (AEC), eq. (17), as a sampled-data controller.

Per machine (index j dropped), with the equilibrium captured before the disturbance
(docs/paper-reading.md restates the damaged equations):
    Ẽ_q = E'_q - E'_q0,  Ṽ_c = V_q - V_q0,  Ṽ_s = V_d0 - V_d,  Ṽ'_s = Ṽ_s tan α_d0,
    α_d0 = δ̃0 - atan2(ψ_p0, ψ_d0),  ψ_p = P_e/V_t,  ψ_d = Q_e/V_t + V_t/x'_d,
    φ1 = cos δ̃ + sin δ̃ tan α_d0,   φ2 = sin δ̃ - cos δ̃ tan α_d0,  φ3 = V_d + V_q tan α_d0,
    φ4 = φ1 tanh(Ẽ_q φ1/μ1),  φ5 = V_t φ2 tanh(Ẽ_q V_t φ2/μ2),
    regressor Y = (Ṽ_c, Ṽ'_s, ω φ3, φ4, φ5),
    dϑ̂_k/dt = γ_k Ẽ_q Y_k  (γ_k = 1 in the paper),   u = -(ϑ̂·Y + c1 Ẽ_q).
(atan2 equals the paper's arctan(ψ_p/ψ_d) for ψ_d > 0, the normal case; it keeps
E'_q0/x'_d = S_d0 cos α_d0 of Remark 1 true otherwise too.)

Sampled-data rule (sample k, period dt): u_k is computed from the current measurement m_k and
the current estimates ϑ̂_k; the adaptive laws are integrated over [t_k, t_k+1) by forward Euler
with the right-hand side of sample k: ϑ̂_{k+1} = ϑ̂_k + dt·(Γ Ẽ_q,k Y_k - σ(ϑ̂_k - ϑ̂_0)), then
(optionally) projected onto ‖ϑ̂ - ϑ̂_0‖ ≤ r. So u_k never depends on m_k through ϑ̂ (no
algebraic loop) and a rejected sample changes nothing. σ = 0 and r = 0 (off) are the paper.
The output limit acts on u only, not on the adaptation (the paper has no limit).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from spm_sim.measurement import LocalMeasurement
from spm_sim.units import OMEGA_S

from .base import Equilibrium, LocalController, LocalMachineParams, OutputLimit
from .estimators import TransientVoltages, dq_voltages
from .settings import ControllerSettings

KAPPA = 0.2785  # Lemma 1: κ = e^-(κ+1)
N_ESTIMATES = 5


def alpha_d(v_t: float, delta_rel: float, p_e: float, q_e: float, x_d_p: float) -> float:
    """α_d = δ̃ - arctan(ψ_p/ψ_d) (nomenclature), with atan2 for the quadrant."""
    psi_p = p_e / v_t
    psi_d = q_e / v_t + v_t / x_d_p
    return delta_rel - math.atan2(psi_p, psi_d)


def nominal_theta_star(params: LocalMachineParams) -> np.ndarray:
    """ϑ1*..ϑ3* re-derived from (12) (docs/paper-reading.md); ϑ4* = λ1/p, ϑ5* = λ2/p unknown: 0."""
    x_d2 = params.x_d - params.x_d_p  # x''_d of the nomenclature (not subtransient)
    return np.array([
        x_d2 / params.x_d_p,
        params.x_q * params.T_d0_p * x_d2 / (params.x_d * params.T_q0_p * params.x_q_p),
        params.T_d0_p * x_d2 / params.x_d,
        0.0,
        0.0,
    ])


def p_coefficient(params: LocalMachineParams) -> float:
    """p = x_d / (T'_d x'_d x''_d) (nomenclature)."""
    return params.x_d / (params.T_d0_p * params.x_d_p * (params.x_d - params.x_d_p))


class AecTerms(NamedTuple):
    """Everything eq. (17) evaluates at one sample (a tuple: made 54 times a step)."""

    e_q_tilde: float
    v_c: float  # Ṽ_c
    v_s_prime: float  # Ṽ'_s
    phi: tuple[float, float, float, float, float]  # φ1..φ5
    regressor: tuple[float, float, float, float, float]  # Y = (Ṽ_c, Ṽ'_s, ω φ3, φ4, φ5)
    zeta: tuple[float, float]  # Lemma-1 arguments ζ1 = Ẽ_q φ1, ζ2 = Ẽ_q V_t φ2


def aec_terms(v_t: float, delta_rel: float, omega: float, e_q_prime: float, eq_v_d: float,
              eq_v_q: float, eq_e_q: float, tan_alpha_d0: float, mu1: float, mu2: float
              ) -> AecTerms:
    """The regressor of eq. (17) from the machine's own quantities and its equilibrium."""
    v_d, v_q = dq_voltages(v_t, delta_rel)
    e_q_tilde = e_q_prime - eq_e_q
    v_c = v_q - eq_v_q
    v_s_prime = (eq_v_d - v_d) * tan_alpha_d0
    s, c = math.sin(delta_rel), math.cos(delta_rel)
    phi1 = c + s * tan_alpha_d0
    phi2 = s - c * tan_alpha_d0
    phi3 = v_d + v_q * tan_alpha_d0
    zeta1 = e_q_tilde * phi1
    zeta2 = e_q_tilde * v_t * phi2
    phi4 = phi1 * math.tanh(zeta1 / mu1)
    phi5 = v_t * phi2 * math.tanh(zeta2 / mu2)
    regressor = (v_c, v_s_prime, omega * phi3, phi4, phi5)
    return AecTerms(e_q_tilde, v_c, v_s_prime, (phi1, phi2, phi3, phi4, phi5), regressor,
                    (zeta1, zeta2))


def as_estimates(values: Any) -> tuple[float, ...]:
    """Five estimates (or gains) as a tuple of floats."""
    out = tuple(float(x) for x in values)
    if len(out) != N_ESTIMATES:
        raise ValueError(f"AEC: {N_ESTIMATES} estimates expected, got {len(out)}")
    return out


def dot(a: tuple[float, ...] | list[float], b: tuple[float, ...] | list[float]) -> float:
    """Σ a_k b_k, in order."""
    total = 0.0
    for x, y in zip(a, b, strict=True):
        total += x * y
    return total


class LyapunovWeights(NamedTuple):
    """One machine's constant weights of the W and Ξ' terms (NaN: a parameter not given)."""

    kinetic: float  # H/ω_s of W's ω² (the paper's H is 2H: H_paper ω²/(2ω_s) = H ω²/ω_s)
    damping: float  # D/ω_s of Ξ''s ω²
    e_q: float  # x_d / (2 x'_d x''_d) of W's Ẽ_q²
    xi_e_q: float  # p (x_d/x'_d + c1) of Ξ''s Ẽ_q²
    xi_e_d: float  # x_q² / (T'_q0 x'_q² (x_q - x'_q)) of Ξ''s Ẽ'_d² (NaN: no such term)
    theta: float  # p/2 of W's Σ ϑ̃²
    theta_star: tuple[float, ...]  # the nominal ϑ*


def lyapunov_weights(p: LocalMachineParams, c1: float) -> LyapunovWeights:
    """The weights, once per controller: W needs x_d, x'_d, T'_d0 (else all NaN but the
    kinetic term); the Ẽ'_d term of Ξ' needs x_q > x'_q and T'_q0."""
    nan = math.nan
    kinetic = p.H / OMEGA_S if math.isfinite(p.H) else nan
    try:
        p.require(("x_d", "x_d_p", "T_d0_p"), "W terms")
        x_d2 = p.x_d - p.x_d_p
        pc = p_coefficient(p)
        e_q, xi_e_q = p.x_d / (2.0 * p.x_d_p * x_d2), pc * (p.x_d / p.x_d_p + c1)
    except (ValueError, ZeroDivisionError):
        return LyapunovWeights(kinetic, nan, nan, nan, nan, nan, (nan,) * N_ESTIMATES)
    xi_e_d = nan
    if all(math.isfinite(v) and v > 0 for v in (p.x_q, p.x_q_p, p.T_q0_p)) and p.x_q > p.x_q_p:
        xi_e_d = p.x_q ** 2 / (p.T_q0_p * p.x_q_p ** 2 * (p.x_q - p.x_q_p))
    try:
        theta_star = tuple(nominal_theta_star(p).tolist())
    except (ZeroDivisionError, ValueError):
        theta_star = (nan,) * N_ESTIMATES
    return LyapunovWeights(kinetic, p.D / OMEGA_S, e_q, xi_e_q, xi_e_d, 0.5 * pc, theta_star)


def lemma1_residual(zeta: float, mu: float) -> float:
    """|ζ| - ζ tanh(ζ/μ), in [0, κ μ] by Lemma 1."""
    return abs(zeta) - zeta * math.tanh(zeta / mu)


class AdaptiveExcitationController(LocalController):
    kind = "aec"
    state_label = "theta_hat"

    def __init__(self, params: LocalMachineParams, settings: ControllerSettings,
                 dt: float) -> None:
        params.require(("x_d_p",), "AEC (α_d0)")
        if settings.estimator.kind in ("algebraic", "ekf"):
            params.require(("x_q_p",), "AEC with the algebraic E'_q source")
        a = settings.aec
        if a.initial_estimates == "nominal":
            params.require(("x_d", "x_q", "x_d_p", "x_q_p", "T_d0_p", "T_q0_p"),
                           "AEC with nominal initial estimates")
        # ϑ̂, ϑ̂(0), Γ, the anchor as tuples of floats: 5 numbers each, updated by 54
        # controllers a step, cost 3-4x less in plain Python than as numpy arrays
        self._gains = as_estimates(a.gains)
        self._theta0 = as_estimates(self._initial_estimates(params, settings))
        self._theta = self._theta0
        self.tan_alpha_d0 = math.nan
        self.alpha_d0 = math.nan
        self.anchor = (math.nan, math.nan, math.nan)  # V_d0, V_q0, E'_q0 in use
        self._terms: AecTerms | None = None
        self._u_raw = 0.0
        self._u = 0.0
        self._omega = 0.0
        self._est: TransientVoltages | None = None
        self._weights = lyapunov_weights(params, a.c1)
        self.samples = 0  # control samples computed
        self.saturated_samples = 0  # ... of which u was limited (settings.limit)
        self._limit = OutputLimit(settings.limit, a.u_max, params, "AEC")
        super().__init__(params, settings, dt)

    @staticmethod
    def _initial_estimates(params: LocalMachineParams, settings: ControllerSettings
                           ) -> np.ndarray:
        a = settings.aec
        if a.initial_estimates == "nominal":
            return nominal_theta_star(params) * np.array(a.nominal_scale, dtype=float)
        if a.initial_estimates == "given":
            return np.array(a.theta0, dtype=float)
        return np.zeros(N_ESTIMATES)

    @property
    def theta_hat(self) -> np.ndarray:
        """The current estimates ϑ̂ (a copy)."""
        return np.array(self._theta)

    @theta_hat.setter
    def theta_hat(self, value: Any) -> None:
        self._theta = as_estimates(value)

    def internal_state(self) -> np.ndarray:
        """The adaptive estimates ϑ̂ (eig linearizes them)."""
        return self.theta_hat

    def set_internal_state(self, xi: Any) -> None:
        self.theta_hat = xi

    def _on_equilibrium(self, eq: Equilibrium) -> None:
        self.alpha_d0 = alpha_d(eq.v_t, eq.delta_rel, eq.p_e, eq.q_e, self.params.x_d_p)
        if abs(math.cos(self.alpha_d0)) < 1e-3:
            raise ValueError(f"AEC: α_d0 = {self.alpha_d0:.4f} rad makes tan α_d0 unbounded")
        self.tan_alpha_d0 = math.tan(self.alpha_d0)
        self._theta = self._theta0  # a new equilibrium restarts the adaptation
        self.anchor = (eq.v_d, eq.v_q, eq.e_q_prime)

    def _control(self, m: LocalMeasurement, est: TransientVoltages) -> float:
        eq = self.equilibrium
        assert eq is not None
        a = self.settings.aec
        v_d0, v_q0, e_q0 = self.anchor
        terms = aec_terms(m.v_t, m.delta_rel, m.omega, est.e_q_prime, v_d0, v_q0, e_q0,
                          self.tan_alpha_d0, a.mu1, a.mu2)
        # u_k from ϑ̂_k (eq. 17: u = -(φ + χ + c1 Ẽ_q))
        law = -(dot(self._theta, terms.regressor) + a.c1 * terms.e_q_tilde)
        self._u_raw = a.output_gain * law
        self._u = self._limit.apply(self._u_raw, m, eq)
        self.samples += 1
        saturated = self._u != self._u_raw
        self.saturated_samples += saturated
        if not (saturated and a.anti_windup == "freeze"):
            self._theta = self._next_estimates(terms)
        if a.reanchor_s > 0.0:
            self.anchor = self._next_anchor(m, est.e_q_prime, a.reanchor_s)
        self._terms = terms
        self._est = est
        self._omega = m.omega
        return self._u

    def _next_anchor(self, m: LocalMeasurement, e_q_prime: float, tau: float
                     ) -> tuple[float, float, float]:
        """The equilibrium in use one sample on: first-order lag towards the measurement."""
        v_d, v_q = dq_voltages(m.v_t, m.delta_rel)
        lag = 1.0 - math.exp(-self.dt / tau)
        return tuple(a + lag * (now - a) for a, now in zip(self.anchor, (v_d, v_q, e_q_prime),
                                                            strict=True))

    def _next_estimates(self, terms: AecTerms) -> tuple[float, ...]:
        """Forward Euler over one sampling period with sample k's right-hand side."""
        a = self.settings.aec
        dt, e_q_tilde, sigma = self.dt, terms.e_q_tilde, a.leakage
        # a loop, not a generator expression: a generator's frame is a cost of its own in a
        # controller whose code is cold at each step (docs/design.md, "Where the CPU of a
        # step goes")
        theta = []
        if sigma > 0.0:
            for th, g, y, th0 in zip(self._theta, self._gains, terms.regressor, self._theta0,
                                     strict=True):
                theta.append(th + dt * (g * e_q_tilde * y - sigma * (th - th0)))
        else:
            for th, g, y in zip(self._theta, self._gains, terms.regressor, strict=True):
                theta.append(th + dt * (g * e_q_tilde * y))
        if a.projection_radius > 0.0:
            offset = [th - th0 for th, th0 in zip(theta, self._theta0, strict=True)]
            norm = math.sqrt(dot(offset, offset))
            if norm > a.projection_radius:
                scale = a.projection_radius / norm
                theta = [th0 + d * scale for th0, d in zip(self._theta0, offset, strict=True)]
        return tuple(theta)

    # --- diagnostics ---------------------------------------------------------------------
    def _lyapunov_terms(self, terms: AecTerms, omega: float) -> dict[str, float]:
        """Controller-local terms of W = E + (p/2) Σ ϑ̃² and of the bound (18).

        NaN where a nominal parameter needed for the term is not given. ϑ̃ uses the nominal
        ϑ* (ϑ4*, ϑ5* taken as 0: λ1, λ2 are unknown).
        """
        w = self._weights
        e2 = terms.e_q_tilde ** 2
        omega2 = omega * omega
        xi = w.damping * omega2 + w.xi_e_q * e2
        eq, est = self.equilibrium, self._est
        e_d_tilde = est.e_d_prime - eq.e_d_prime if eq is not None and est else math.nan
        if not math.isnan(w.xi_e_d) and math.isfinite(e_d_tilde):
            xi += w.xi_e_d * e_d_tilde ** 2
        offset = [th - star for th, star in zip(self._theta, w.theta_star, strict=True)]
        return {"w_kinetic": w.kinetic * omega2, "w_e_q": w.e_q * e2,
                "w_theta": w.theta * dot(offset, offset), "xi_prime": xi}

    def diagnostics(self) -> dict[str, Any]:
        d = super().diagnostics()
        a = self.settings.aec
        d.update({"estimates": list(self._theta),
                  "alpha_d0": self.alpha_d0, "u": self._u, "u_unlimited": self._u_raw,
                  "saturated": self._u != self._u_raw})
        terms = self._terms
        if terms is None:
            return d
        regressor = list(terms.regressor)
        r1 = lemma1_residual(terms.zeta[0], a.mu1)
        r2 = lemma1_residual(terms.zeta[1], a.mu2)
        d.update({
            "e_q_tilde": terms.e_q_tilde,
            "e_q_prime_used": float(self._est.e_q_prime) if self._est else math.nan,
            "v_c_tilde": terms.v_c, "v_s_prime_tilde": terms.v_s_prime,
            "phi": list(terms.phi), "regressor": regressor,
            # Θ terms of (18): λ(|ζ| - ζ tanh(ζ/μ)) ≤ κ μ λ; the residuals are λ-free.
            "lemma1_residuals": [r1, r2],
            "lemma1_bounds": [KAPPA * a.mu1, KAPPA * a.mu2],
        })
        lyap = self._lyapunov_terms(terms, self._omega)
        d.update(lyap)
        parts = (lyap["w_kinetic"], lyap["w_e_q"], lyap["w_theta"])
        d["lyapunov_w"] = sum(parts) if all(math.isfinite(x) for x in parts) else math.nan
        return d
