"""Turbine governors, vectorized over units: PSS/E TGOV1 as ANDES 2.0 defines it
(andes/models/governor/tgov1.py, TGOV1 without dead band).

Per unit (system base: R scaled by S_b/S_n, V_MAX, V_MIN, D_t by S_n/S_b, as ANDES does;
ω_dev = ω/ω_s, ω the plant's speed deviation in rad/s):
    P_d = τ_m0 - ω_dev / R                       (ANDES: (P_ref - ω_dev) / R, P_ref = τ_m0 R)
    T_1 dP_v/dt = P_d - P_v, non-windup P_v in [V_MIN, V_MAX]     (valve, LagAntiWindup:
        its derivative never frozen here, the solver holds P_v at a limit by the trapezoid
        target, spm_sim.dae limit_by_target)
    T_3 dx_LL/dt = P_v - x_LL,  y_LL = (T_2/T_3)(P_v - x_LL) + x_LL    (LeadLag T_2 / T_3)
    τ_m = y_LL - D_t ω_dev
States: all units' P_v, then all units' x_LL. T_1 and T_3 must be > 0 (ANDES's zero-time-
constant forms are not modelled: refused with the unit named).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spm_sim.units import OMEGA_S

TGOV1_FIELDS = ("R", "T1", "VMAX", "VMIN", "T2", "T3", "Dt")  # the dyr record's order


@dataclass
class Tgov1Params:
    """Per-unit TGOV1 data on the system base (arrays)."""

    R: np.ndarray
    T1: np.ndarray
    VMAX: np.ndarray
    VMIN: np.ndarray
    T2: np.ndarray
    T3: np.ndarray
    Dt: np.ndarray


class Tgov1Bank:
    """TGOV1 units (module docstring)."""

    KIND = "TGOV1"
    # state-major layout (module docstring): state k of unit i is x[k n_units + i]; the
    # small-signal analysis names the states from this (spm_sim.small_signal.bank_states)
    STATE_ORDER = ("P_v", "x_LL")

    def __init__(self, p: Tgov1Params):
        for name in ("R", "T1", "T3"):
            bad = np.flatnonzero(~(getattr(p, name) > 0.0))
            if bad.size:
                raise ValueError(f"TGOV1: {name} must be > 0 (units {bad.tolist()})")
        if np.any(p.VMIN > p.VMAX):
            raise ValueError("TGOV1: VMIN > VMAX")
        self.p = p
        self.n_units = len(p.R)
        self.n_states = 2 * self.n_units
        self.tm0 = np.zeros(self.n_units)
        self._lead = p.T2 / p.T3

    def initialize(self, tm0: np.ndarray) -> np.ndarray:
        """Steady state at τ_m0 (ω = 0)."""
        tm0 = np.asarray(tm0, dtype=float)
        bad = np.flatnonzero((tm0 > self.p.VMAX) | (tm0 < self.p.VMIN))
        if bad.size:
            raise ValueError(f"TGOV1 units {bad.tolist()}: τ_m0 outside [VMIN, VMAX]")
        self.tm0 = tm0.copy()
        return np.concatenate([tm0, tm0])

    def _split(self, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self.n_units
        return xs[:n], xs[n:]

    def torque(self, xs: np.ndarray, omega: np.ndarray) -> np.ndarray:
        pv, xll = self._split(xs)
        return self._lead * (pv - xll) + xll - self.p.Dt * omega / OMEGA_S

    def derivatives(self, xs: np.ndarray, omega: np.ndarray) -> np.ndarray:
        pv, xll = self._split(xs)
        p = self.p
        f_pv = (self.tm0 - omega / (OMEGA_S * p.R) - pv) / p.T1
        return np.concatenate([f_pv, (pv - xll) / p.T3])

    def jacobian(self, xs: np.ndarray, omega: np.ndarray) -> dict[str, np.ndarray]:
        """Per-unit entries: d f_pv/d(P_v, ω), d f_ll/d(P_v, x_LL), d τ_m/d(P_v, x_LL, ω)."""
        p = self.p
        return {"pv_pv": -1.0 / p.T1, "pv_omega": -1.0 / (OMEGA_S * p.R * p.T1),
                "ll_pv": 1.0 / p.T3, "ll_ll": -1.0 / p.T3,
                "tm_pv": self._lead, "tm_ll": 1.0 - self._lead, "tm_omega": -p.Dt / OMEGA_S}

    def box_limits(self) -> tuple[np.ndarray, np.ndarray]:
        inf = np.full(self.n_units, np.inf)
        return np.concatenate([self.p.VMIN, -inf]), np.concatenate([self.p.VMAX, inf])
