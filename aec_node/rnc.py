"""RNC baseline: decentralized direct-feedback-linearizing (DFL) excitation control designed on
the reduced-network, flux-decay (third-order) machine model.

Sources (the paper's [18] cannot be identified: its reference list is missing):
  Y. Wang, D. J. Hill, R. H. Middleton, L. Gao, "Transient stability enhancement and voltage
  regulation of power systems", IEEE Trans. Power Systems 8(2):620-627, 1993 (DFL on the
  flux-decay model: the excitation makes the electrical-power dynamics linear);
  Y. Wang, G. Guo, D. J. Hill, "Robust decentralized nonlinear controller design for
  multimachine power systems", Automatica 33(9):1725-1733, 1997, and
  Y. Guo, D. J. Hill, Y. Wang, "Nonlinear decentralized control of large-scale power
  systems", Automatica 36(9):1275-1289, 2000 (the decentralized multimachine form, with the
  interconnection terms treated as a bounded disturbance γ_i(t)).
The equations below are re-derived for this project's axes and measurements (not copied):

Design model (flux decay, RNM, paper's axes where I_d is the negative of Sauer-Pai's):
    dδ/dt = ω,  dω/dt = -(D/2H) ω + (ω_s/2H)(P_m - P_e),
    T'_d0 dE'_q/dt = E_f - E_q,   E_q = E'_q - (x_d - x'_d) I_d,
    P_e = E'_q I_q,   Q_int = -E'_q I_d  (reactive power behind x'_d).
Differentiating P_e: T'_d0 dP_e/dt = (E_f - E_q) I_q - T'_d0 Q_int ω + T'_d0 γ(t), γ = the
interconnection terms (other machines' E'_q and ω), not available locally. The DFL choice
    E_f = E_q + (T'_d0 Q_int ω - ΔP_e + v_f) / I_q,    ΔP_e = P_e - P_m0 (P_m0 = P_e0)
gives the linear T'_d0 dΔP_e/dt = -ΔP_e + v_f + T'_d0 γ, closed by the local linear loop
    v_f = k_δ Δδ̃ + k_ω ω - k_P ΔP_e.
Gains: pole placement of the (ω, ΔP_e) pair (k_δ = 0) per machine from its own H, D, T'_d0:
s² + 2ζω_n s + ω_n² with (1 + k_P)/T'_d0 = 2ζω_n - D/(2H) and
k_ω = (ω_n² - (D/2H)(1 + k_P)/T'_d0) T'_d0 (2H/ω_s). (The cited papers use Riccati-based robust
gains; pole placement is this project's simplification, documented in docs/controllers.md.)

Output: the plant adds u on top of its exciter (AVR summing) or to E_fd0, so the RNC returns
u = E_f - E_f0 with E_f0 = E_q0, the design model's steady-state field voltage (equal to the
two-axis plant's E_fd0). The DFL divides by I_q: |I_q| is floored at i_q_min (sign kept)
during transients, and a unit whose equilibrium |I_q0| < i_q_min (a synchronous condenser,
P_e0 ~ 0: the field cannot linearize P_e there) returns u = 0, i.e. keeps its exciter alone
(both our additions, not in the cited papers).
Measured locally: V_t, δ̃, ω, P_e, Q_e (I_d, I_q from them), E'_q (measured or estimated).
"""

from __future__ import annotations

import math
from typing import Any

from spm_sim.measurement import LocalMeasurement
from spm_sim.units import OMEGA_S

from .base import Equilibrium, LocalController, LocalMachineParams, OutputLimit
from .estimators import TransientVoltages
from .settings import ControllerSettings, RncSettings


def pole_placement_gains(params: LocalMachineParams, s: RncSettings) -> tuple[float, float]:
    """(k_ω, k_P) placing the linearized (ω, ΔP_e) pair at s² + 2ζω_n s + ω_n²."""
    a = params.D / (2.0 * params.H)  # mechanical damping rate, 1/s
    b = OMEGA_S / (2.0 * params.H)  # dω/dt per pu of ΔP_e
    c = 2.0 * s.zeta * s.omega_n - a  # required (1 + k_P)/T'_d0
    k_p = c * params.T_d0_p - 1.0
    k_omega = (s.omega_n ** 2 - a * c) * params.T_d0_p / b
    return k_omega, k_p


def back_emf(e_q_prime: float, i_d: float, params: LocalMachineParams) -> float:
    """E_q = E'_q - (x_d - x'_d) I_d (paper's axes)."""
    return e_q_prime - (params.x_d - params.x_d_p) * i_d


def floored(i_q: float, i_min: float) -> float:
    """I_q with |I_q| >= i_min, sign kept (0 counts as positive)."""
    return i_q if abs(i_q) >= i_min else math.copysign(i_min, i_q)


class FeedbackLinearizingController(LocalController):
    kind = "rnc"

    def __init__(self, params: LocalMachineParams, settings: ControllerSettings,
                 dt: float) -> None:
        params.require(("x_d", "x_d_p", "T_d0_p", "H"), "RNC")
        if not (math.isfinite(params.D) and params.D >= 0.0):
            raise ValueError("RNC needs a finite machine parameter D >= 0")
        self.k_omega, self.k_p = pole_placement_gains(params, settings.rnc)
        self.e_q0 = math.nan  # E_q at the equilibrium = E_f0 of the design model
        self.passive = False  # True for units with |I_q0| < i_q_min (condensers)
        self._diag: dict[str, float] = {}
        self._limit = OutputLimit(settings.limit, settings.rnc.u_max, params, "RNC")
        super().__init__(params, settings, dt)

    def _on_equilibrium(self, eq: Equilibrium) -> None:
        self.e_q0 = back_emf(eq.e_q_prime, eq.i_d, self.params)
        # The DFL acts on P_e through I_q: with I_q0 ~ 0 (a synchronous condenser) there is
        # nothing to linearize, so such a unit keeps its exciter alone (u = 0).
        self.passive = abs(eq.i_q) < self.settings.rnc.i_q_min

    def _control(self, m: LocalMeasurement, est: TransientVoltages) -> float:
        eq = self.equilibrium
        assert eq is not None
        p, r = self.params, self.settings.rnc
        e_q = back_emf(est.e_q_prime, est.i_d, p)
        q_int = -est.e_q_prime * est.i_d
        d_p = m.p_e - eq.p_e
        d_delta = m.delta_rel - eq.delta_rel
        v_f = r.k_delta * d_delta + self.k_omega * m.omega - self.k_p * d_p
        i_q = floored(est.i_q, r.i_q_min)
        if self.passive:
            self._diag = {"e_q_tilde": est.e_q_prime - eq.e_q_prime, "u": 0.0,
                          "u_unlimited": 0.0}
            return 0.0
        e_f_offset = (e_q - self.e_q0) + (p.T_d0_p * q_int * m.omega - d_p + v_f) / i_q
        u_raw = r.output_gain * e_f_offset
        u = self._limit.apply(u_raw, m, eq)
        self._diag = {"e_q_tilde": est.e_q_prime - eq.e_q_prime, "back_emf": e_q,
                      "q_internal": q_int, "delta_p_e": d_p, "v_f": v_f, "i_q_used": i_q,
                      "e_f_offset": e_f_offset, "u": u, "u_unlimited": u_raw}
        return u

    def diagnostics(self) -> dict[str, Any]:
        d = super().diagnostics()
        d.update({"k_omega": self.k_omega, "k_p": self.k_p, "e_f0": self.e_q0,
                  "passive": self.passive})
        d.update(self._diag)
        if self._diag:
            d["saturated"] = self._diag["u"] != self._diag["u_unlimited"]
        return d
