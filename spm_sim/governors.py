"""Turbine governors, vectorized over units: PSS/E TGOV1 as ANDES 2.0 defines it
(andes/models/governor/tgov1.py, TGOV1 without dead band) and PSS/E IEEEG1 (IEEE type 1
speed governor, below: Ieeeg1Bank, andes/models/governor/ieeeg1.py).

Every bank gives the plant (spm_sim.spm_model) the same interface: initialize(τ_m0),
torque(x, ω), derivatives(x, ω), box_limits(), unit_states(k) (bank-local indices of unit k's
states) and jacobian_triplets(x, ω) -> GovernorJacobian (bank-local entries).

TGOV1.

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
class GovernorJacobian:
    """A governor bank's Jacobian entries, bank-local: df/dx (rows, cols, values), df/dω
    (rows, units, values), dτ_m/dx (units, cols, values) and dτ_m/dω (one value per unit).
    Duplicate entries add up."""

    fx: tuple[np.ndarray, np.ndarray, np.ndarray]
    fw: tuple[np.ndarray, np.ndarray, np.ndarray]
    tx: tuple[np.ndarray, np.ndarray, np.ndarray]
    tw: np.ndarray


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

    def unit_states(self, k: int) -> np.ndarray:
        return np.array([k, k + self.n_units])

    def jacobian_triplets(self, xs: np.ndarray, omega: np.ndarray) -> GovernorJacobian:
        d = self.jacobian(xs, omega)
        n = self.n_units
        u = np.arange(n)
        return GovernorJacobian(
            fx=(np.concatenate([u, u + n, u + n]), np.concatenate([u, u, u + n]),
                np.concatenate([d["pv_pv"], d["ll_pv"], d["ll_ll"]])),
            fw=(u, u, d["pv_omega"]),
            tx=(np.concatenate([u, u]), np.concatenate([u, u + n]),
                np.concatenate([d["tm_pv"], d["tm_ll"]])),
            tw=d["tm_omega"])


# ----------------------------------------------------------------------------------- IEEEG1
# the dyr record's order after BUS 'IEEEG1' ID (PSS/E; ANDES psse-dyr.yaml)
IEEEG1_FIELDS = ("BUS2", "ID2", "K", "T1", "T2", "T3", "UO", "UC", "PMAX", "PMIN", "T4",
                 "K1", "K2", "T5", "K3", "K4", "T6", "K5", "K6", "T7", "K7", "K8")
IEEEG1_LAGS = ("T4", "T5", "T6", "T7")  # the four steam stages, in order
IEEEG1_HP = ("K1", "K3", "K5", "K7")  # each stage's high-pressure fraction
IEEEG1_LP = ("K2", "K4", "K6", "K8")  # low-pressure fractions: the second machine's


@dataclass
class Ieeeg1Params:
    """Per-unit IEEEG1 data: K, PMAX, PMIN on the system base (times S_n/S_b, as ANDES
    converts these 'power' parameters), UO and UC as given (ANDES does not convert them), the
    fractions K1..K8 as given."""

    K: np.ndarray
    T1: np.ndarray
    T2: np.ndarray
    T3: np.ndarray
    UO: np.ndarray
    UC: np.ndarray
    PMAX: np.ndarray
    PMIN: np.ndarray
    T4: np.ndarray
    T5: np.ndarray
    T6: np.ndarray
    T7: np.ndarray
    K1: np.ndarray
    K2: np.ndarray
    K3: np.ndarray
    K4: np.ndarray
    K5: np.ndarray
    K6: np.ndarray
    K7: np.ndarray
    K8: np.ndarray
    units: tuple[str, ...] = ()  # each unit's name for messages ("bus 2 id 1")


class Ieeeg1Bank:
    """PSS/E IEEEG1 units as ANDES 2.0 defines them (andes/models/governor/ieeeg1.py), the
    single-machine form.

    Per unit (ω_dev = ω/ω_s; system base as Ieeeg1Params says):
        w_d = -ω_dev
        T_1 dx_L/dt = w_d - x_L,  y_L = K (T_2/T_1)(w_d - x_L) + K x_L   (LeadLag; T_1 = 0:
                                                                            y_L = K w_d)
        v_s = (y_L + τ_m0 - P) / T_3,  v_sl = clip(v_s, U_C, U_O)         (HardLimiter)
        dP/dt = v_sl, P in [P_MIN, P_MAX]     (IntegratorAntiWindup: held by the solver's
                                               trapezoid target, spm_sim.dae limit_by_target)
        T_k dy_k/dt = y_{k-1} - y_k, k = 4..7, y_3 = P                    (Lag; T_k = 0: y_k
                                                                            = y_{k-1})
        τ_m = (K_1 y_4 + K_3 y_5 + K_5 y_6 + K_7 y_7) / ΣK_i              (ANDES normalizes
                                                                            K_1..K_8 by ΣK_i)
    A zero T_k (or T_1) removes that state: ANDES keeps it as a state with a zero time
    constant, whose trapezoid equation 0 = f_n + f_{n+1} holds f at 0 from the steady start,
    the algebraic equation used here. States, block-major: x_L (units with T_1 > 0), P (all),
    y_4 .. y_7 (units with T_k > 0).

    Not modelled (refused naming the unit): the double-shaft form (a second machine BUS2 on
    the low-pressure outputs K2, K4, K6, K8; ANDES's tm2) and, without one, non-zero
    low-pressure fractions (ANDES then drops their power, so τ_m0 would not be a steady
    state); T_3 <= 0; negative time constants.
    """

    KIND = "IEEEG1"

    def __init__(self, p: Ieeeg1Params):
        self.p = p
        self.n_units = n = len(p.K)
        names = p.units or tuple(f"unit {k}" for k in range(n))
        self._check(p, names)
        ksum = sum(getattr(p, k) for k in (*IEEEG1_HP, *IEEEG1_LP))
        self._hp = [getattr(p, k) / ksum for k in IEEEG1_HP]
        has_ll = p.T1 > 0.0
        self._ll_units = np.flatnonzero(has_ll)
        self._lead = np.where(has_ll, p.T2 / np.where(has_ll, p.T1, 1.0), 1.0)
        pos = len(self._ll_units)
        self._i_ll = np.arange(pos)
        self.i_valve = pos + np.arange(n)  # the valve positions P, one per unit
        pos += n
        self._stages: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        for name in IEEEG1_LAGS:  # (units with the state, their indices, T)
            t = getattr(p, name)
            units = np.flatnonzero(t > 0.0)
            self._stages.append((units, pos + np.arange(len(units)), t[units]))
            pos += len(units)
        self.n_states = pos
        self._unit_of = np.empty(pos, dtype=int)
        self._unit_of[self._i_ll] = self._ll_units
        self._unit_of[self.i_valve] = np.arange(n)
        for units, idx, _ in self._stages:
            self._unit_of[idx] = units
        # per stage, the state index that gives each unit's stage output (a zero T_k passes
        # its input on) and the input's index of each stage state
        self._out_idx: list[np.ndarray] = []
        self._in_idx: list[np.ndarray] = []
        cur = self.i_valve.copy()
        for units, idx, _ in self._stages:
            self._in_idx.append(cur[units].copy())
            cur[units] = idx
            self._out_idx.append(cur.copy())
        self.tm0 = np.zeros(n)

    @staticmethod
    def _check(p: Ieeeg1Params, names: tuple[str, ...]) -> None:
        def refuse(mask: np.ndarray, why: str) -> None:
            bad = np.flatnonzero(mask)
            if bad.size:
                raise ValueError(f"IEEEG1 {', '.join(names[k] for k in bad)}: {why}")
        refuse(~(p.T3 > 0.0), "T3 must be > 0")
        for name in ("T1", "T2", "T4", "T5", "T6", "T7"):
            refuse(getattr(p, name) < 0.0, f"{name} must be >= 0")
        refuse(p.PMIN > p.PMAX, "PMIN > PMAX")
        refuse(p.UC > p.UO, "UC > UO")
        lp = sum(np.abs(getattr(p, k)) for k in IEEEG1_LP)
        refuse(lp != 0.0, "K2, K4, K6, K8 (the low-pressure shaft's fractions) must be 0: "
               "the double-shaft form (a second machine) is not modelled")
        ksum = sum(getattr(p, k) for k in IEEEG1_HP)
        refuse(~(ksum > 0.0), "K1 + K3 + K5 + K7 must be > 0")

    def initialize(self, tm0: np.ndarray) -> np.ndarray:
        """Steady state at τ_m0 (ω = 0): every stage at τ_m0, the lead-lag at 0."""
        tm0 = np.asarray(tm0, dtype=float)
        bad = np.flatnonzero((tm0 > self.p.PMAX) | (tm0 < self.p.PMIN))
        if bad.size:
            names = self.p.units or tuple(f"unit {k}" for k in range(self.n_units))
            raise ValueError(f"IEEEG1 {', '.join(names[k] for k in bad)}: τ_m0 outside "
                             "[PMIN, PMAX]")
        self.tm0 = tm0.copy()
        x0 = np.empty(self.n_states)
        x0[self._i_ll] = 0.0
        x0[self.i_valve] = tm0
        for units, idx, _ in self._stages:
            x0[idx] = tm0[units]
        return x0

    def _lead_lag(self, xs: np.ndarray, omega: np.ndarray) -> np.ndarray:
        wd = -omega / OMEGA_S
        xl = wd.copy()  # T_1 = 0: no state, y_L = K w_d
        xl[self._ll_units] = xs[self._i_ll]
        return self.p.K * (self._lead * (wd - xl) + xl)

    def valve_speed(self, xs: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """v_sl and its slope (1 inside the rate limits, 0 at or beyond them)."""
        vs = (self._lead_lag(xs, omega) + self.tm0 - xs[self.i_valve]) / self.p.T3
        inside = (vs > self.p.UC) & (vs < self.p.UO)
        return np.clip(vs, self.p.UC, self.p.UO), inside.astype(float)

    def torque(self, xs: np.ndarray, omega: np.ndarray) -> np.ndarray:
        return sum(k * xs[out] for k, out in zip(self._hp, self._out_idx, strict=True))

    def derivatives(self, xs: np.ndarray, omega: np.ndarray) -> np.ndarray:
        f = np.empty(self.n_states)
        u = self._ll_units
        wd = -omega[u] / OMEGA_S
        f[self._i_ll] = (wd - xs[self._i_ll]) / self.p.T1[u]
        f[self.i_valve] = self.valve_speed(xs, omega)[0]
        for (_, idx, t), src in zip(self._stages, self._in_idx, strict=True):
            f[idx] = (xs[src] - xs[idx]) / t
        return f

    def jacobian_triplets(self, xs: np.ndarray, omega: np.ndarray) -> GovernorJacobian:
        p, n = self.p, self.n_units
        _, s = self.valve_speed(xs, omega)
        g = s / p.T3  # d f_P / d(y_L + τ_m0 - P)
        u = self._ll_units
        rows, cols, vals = [self._i_ll, self.i_valve], [self._i_ll, self.i_valve], \
            [-1.0 / p.T1[u], -g]
        rows.append(self.i_valve[u])  # f_P through y_L's x_L
        cols.append(self._i_ll)
        vals.append(g[u] * p.K[u] * (1.0 - self._lead[u]))
        for (_, idx, t), src in zip(self._stages, self._in_idx, strict=True):
            rows += [idx, idx]
            cols += [src, idx]
            vals += [1.0 / t, -1.0 / t]
        units = np.arange(n)
        fw = (np.concatenate([self._i_ll, self.i_valve]), np.concatenate([u, units]),
              np.concatenate([-1.0 / (OMEGA_S * p.T1[u]),
                              -g * p.K * self._lead / OMEGA_S]))
        tx = (np.concatenate([units] * 4), np.concatenate(self._out_idx),
              np.concatenate(self._hp))
        return GovernorJacobian(fx=(np.concatenate(rows), np.concatenate(cols),
                                    np.concatenate(vals)),
                                fw=fw, tx=tx, tw=np.zeros(n))

    def box_limits(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.full(self.n_states, -np.inf)
        hi = np.full(self.n_states, np.inf)
        lo[self.i_valve], hi[self.i_valve] = self.p.PMIN, self.p.PMAX
        return lo, hi

    def unit_states(self, k: int) -> np.ndarray:
        return np.flatnonzero(self._unit_of == k)

    def state_labels(self) -> list[tuple[int, str]]:
        """(unit, name) of each state, in bank order (spm_sim.banks.bank_states): a unit has
        only the lead-lag and steam stages its data give time constants for."""
        names = np.empty(self.n_states, dtype=object)
        names[self._i_ll], names[self.i_valve] = "x_LL", "P"
        for name, (_, idx, _) in zip(IEEEG1_LAGS, self._stages, strict=True):
            names[idx] = f"x_{name}"
        return [(int(u), str(n)) for u, n in zip(self._unit_of, names, strict=True)]
