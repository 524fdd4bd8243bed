"""PSS/E SEXS as ANDES 2.0 defines it (andes/models/exciter/sexs.py), vectorized over units.

Per unit (u at the summing junction, where ANDES sums a PSS's output: the stabilizer hook):
    V_I = V_REF + u - V_T                  (no transducer lag: ANDES reads the bus voltage)
    T_A = (T_A/T_B) T_B,  T_B dV_LL/dt = V_I - V_LL,  y = V_LL + (T_A/T_B)(V_I - V_LL)
                                           (state if T_B > 0, else y = V_I: ANDES's zero_out)
    T_E dE_FD/dt = K y - E_FD, anti-windup [E_MIN, E_MAX]
Initialization: E_FD0 within [E_MIN, E_MAX], V_LL0 = E_FD0/K, V_REF = V_T0 + E_FD0/K.
STATE_ORDER within a unit: V_LL, E_FD. Refused, naming the unit: T_E <= 0 (ANDES integrates
E_FD as a lag state; its zero-time-constant form is not modelled), K = 0 (ANDES requires it
non-zero), negative T_B or T_A/T_B.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import scipy.sparse as sp

from .common import ExciterBankBase, ExciterInitError, _Layout, _params_array

SEXS_DEFAULTS: dict[str, float] = {  # ANDES's defaults
    "TA_TB": 0.4, "T_B": 5.0, "K": 20.0, "T_E": 1.0, "E_MIN": -99.0, "E_MAX": 99.0,
}


class SEXSBank(ExciterBankBase):
    """SEXS units (module docstring)."""

    KIND = "SEXS"
    STATE_ORDER = ("V_LL", "E_FD")
    freeze_at_limits = False  # ANDES's AntiWindup: limits by the trapezoid target

    def __init__(self, params_list: Sequence[Mapping[str, float]]):
        p = _params_array(params_list, SEXS_DEFAULTS, self.KIND)
        self.params = p
        self.n_units = len(params_list)
        for bad, what in ((~(p["T_E"] > 0.0), "T_E must be > 0 (E_FD is a lag state)"),
                          (p["K"] == 0.0, "K must be non-zero"),
                          ((p["T_B"] < 0.0) | (p["TA_TB"] < 0.0), "negative time constant"),
                          (p["E_MIN"] > p["E_MAX"], "E_MIN > E_MAX")):
            units = np.flatnonzero(bad)
            if units.size:
                raise ValueError(f"SEXS unit {int(units[0])}: {what} (units {units.tolist()})")
        has_ll = p["T_B"] > 0.0
        self._r = np.where(has_ll, p["TA_TB"], 1.0)  # T_A/T_B; T_B = 0 makes T_A = 0 too
        self._tb = np.where(has_ll, p["T_B"], 1.0)
        self._zeros = np.zeros(self.n_units)
        self.vref = np.zeros(self.n_units)
        self._layout = _Layout(self.STATE_ORDER, {"V_LL": has_ll,
                                                  "E_FD": np.ones(self.n_units, dtype=bool)})
        self.n_states = self._layout.n_states
        self.state_offsets = self._layout.offsets
        self.state_names = self._layout.names
        self._i = self._layout.index
        self._u = self._layout.units
        units = np.arange(self.n_units)
        self.defd_dx = sp.csr_matrix((np.ones(self.n_units), (units, self._i["E_FD"])),
                                     shape=(self.n_units, self.n_states))
        self._build_jacobian()

    def _build_jacobian(self) -> None:
        """The Jacobian is constant (a linear model; the limits act through the solver)."""
        p = self.params
        n, m = self.n_states, self.n_units
        ul, il, ie = self._u["V_LL"], self._i["V_LL"], self._i["E_FD"]
        g = p["K"] / p["T_E"]  # dE_FD'/dy
        dy_dvi = self._r
        rows = np.concatenate([il, ie[ul], ie])
        cols = np.concatenate([il, il, ie])
        vals = np.concatenate([-1.0 / self._tb[ul], g[ul] * (1.0 - self._r[ul]),
                               -1.0 / p["T_E"]])
        self._dfdx = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
        # V_I = V_REF + u - V_T: the V_LL rows and the E_FD rows (through y) see it
        k_vi = np.zeros(n)
        k_vi[il] = 1.0 / self._tb[ul]
        k_vi[ie] = g * dy_dvi
        rows_u = np.concatenate([il, ie])
        cols_u = np.concatenate([ul, np.arange(m)])
        self._dfdu = sp.csr_matrix((k_vi[rows_u], (rows_u, cols_u)), shape=(n, m))
        self._dfdvt = -self._dfdu

    def initialize(self, efd0: np.ndarray, vt0: np.ndarray,
                   ifd0: np.ndarray | None = None) -> np.ndarray:
        efd0, vt0 = self._check_init_inputs(efd0, vt0, self.n_units)
        p = self.params
        out = np.flatnonzero((efd0 < p["E_MIN"]) | (efd0 > p["E_MAX"]))
        if out.size:
            i = int(out[0])
            raise ExciterInitError(f"SEXS unit {i}: E_FD0 = {efd0[i]:.4g} outside [E_MIN, "
                                   f"E_MAX] = [{p['E_MIN'][i]:.4g}, {p['E_MAX'][i]:.4g}] "
                                   f"(units {out.tolist()})")
        y0 = efd0 / p["K"]
        self.vref = vt0 + y0
        x0 = np.empty(self.n_states)
        x0[self._i["V_LL"]] = y0[self._u["V_LL"]]
        x0[self._i["E_FD"]] = efd0
        return x0

    def derivatives(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                    ifd: np.ndarray | None = None) -> np.ndarray:
        p = self.params
        vi = self.vref + u - vt
        vll = vi.copy()
        vll[self._u["V_LL"]] = x[self._i["V_LL"]]
        y = vll + self._r * (vi - vll)
        efd = x[self._i["E_FD"]]
        dx = np.empty(self.n_states)
        ul = self._u["V_LL"]
        dx[self._i["V_LL"]] = (vi[ul] - vll[ul]) / self._tb[ul]
        dx[self._i["E_FD"]] = (p["K"] * y - efd) / p["T_E"]
        return dx

    def jacobian(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                 ifd: np.ndarray | None = None
                 ) -> tuple[sp.csr_matrix, sp.csr_matrix, sp.csr_matrix]:
        """(df/dx, df/dV_T, df/du): constant (copies: the caller owns them)."""
        return self._dfdx.copy(), self._dfdvt.copy(), self._dfdu.copy()

    def _state_limits(self, ifd, vt=None):
        p = self.params
        return {"E_FD": (p["E_MIN"], p["E_MAX"])}
