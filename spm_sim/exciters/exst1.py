"""PSS/E EXST1 as ANDES 2.0 defines it (andes/models/exciter/exst1.py), vectorized over units.

Per unit (u at the summing junction, where ANDES sums a PSS's output):
    T_R dV_C/dt = V_T - V_C                          (state if T_R > 0, else V_C = V_T)
    V_I = V_REF + u - V_C - V_F,  V_F = (K_F/T_F)(V_R - X_W),  T_F dX_W/dt = V_R - X_W
    V_L = clip(V_I, V_IMIN, V_IMAX)                   (hard limit)
    T_B dV_LL/dt = V_L - V_LL, y = V_LL + (T_C/T_B)(V_L - V_LL)  (state if T_B > 0, else y = V_L)
    T_A dV_R/dt = K_A y - V_R
    E_FD = V_R, or V_FMAX / V_FMIN where V_F lies beyond them (ANDES's output limiter tests
           the rate feedback V_F, not V_R: taken over as it is), V_FMAX = V_RMAX - K_C X_ad I_fd,
           V_FMIN = V_RMIN - K_C X_ad I_fd (PSS/E's I_FD, ANDES's XadIfd)
STATE_ORDER within a unit: V_C, V_LL, V_R, X_W. The input hard limit is left out of the
Jacobian. With K_C != 0 on a unit E_FD reads the field current: the bank is then a
``stator_input`` bank (spm_sim.exciters.esst3a says what that asks; only I_fd enters here),
and E_FD's slopes at the output limit are -K_C by X_ad I_fd and 0 by the states.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import scipy.sparse as sp

from .common import ExciterBankBase, _check_positive, _Layout, _params_array
from .esst3a import STATOR_NAMES

EXST1_DEFAULTS: dict[str, float] = {  # ANDES's defaults
    "T_R": 0.01, "V_IMAX": 0.2, "V_IMIN": 0.0, "T_C": 1.0, "T_B": 1.0, "K_A": 80.0,
    "T_A": 0.05, "V_RMAX": 8.0, "V_RMIN": -3.0, "K_C": 0.0, "K_F": 0.1, "T_F": 1.0,
}


class EXST1Bank(ExciterBankBase):
    """EXST1 units (module docstring)."""

    KIND = "EXST1"
    STATE_ORDER = ("V_C", "V_LL", "V_R", "X_W")
    freeze_at_limits = False  # no non-windup limit

    def __init__(self, params_list: Sequence[Mapping[str, float]]):
        p = _params_array(params_list, EXST1_DEFAULTS, self.KIND)
        self.params = p
        self.n_units = len(params_list)
        _check_positive(p, ("T_A", "K_A", "T_F"), self.KIND)
        # E_FD reads X_ad I_fd through the output limits (module docstring)
        self.stator_input = bool(np.any(p["K_C"] != 0.0))
        if np.any(p["T_R"] < 0.0) or np.any(p["T_B"] < 0.0):
            raise ValueError("EXST1: negative time constant")
        self._r = np.where(p["T_B"] > 0.0, p["T_C"] / np.where(p["T_B"] > 0.0, p["T_B"], 1.0),
                           1.0)
        self._kw = p["K_F"] / p["T_F"]
        self._tr = np.where(p["T_R"] > 0.0, p["T_R"], 1.0)
        self._tb = np.where(p["T_B"] > 0.0, p["T_B"], 1.0)
        self._zeros = np.zeros(self.n_units)
        self.vref = np.zeros(self.n_units)
        always = np.ones(self.n_units, dtype=bool)
        self._setup_layout({"V_C": p["T_R"] > 0.0, "V_LL": p["T_B"] > 0.0, "V_R": always,
                            "X_W": always})
        # defd_dx: E_FD = V_R (the base class points it at E_FD; here that is V_R)
        self.defd_dx = sp.csr_matrix((np.ones(self.n_units),
                                      (np.arange(self.n_units), self._i["V_R"])),
                                     shape=(self.n_units, self.n_states))

    def _setup_layout(self, present) -> None:
        # the base class's layout with V_R as the field voltage state
        self._layout = _Layout(self.STATE_ORDER, present)
        self.n_states = self._layout.n_states
        self.state_offsets = self._layout.offsets
        self.state_names = self._layout.names
        self._i = self._layout.index
        self._u = self._layout.units

    def _get(self, x: np.ndarray, name: str, fill: np.ndarray) -> np.ndarray:
        out = np.array(fill, dtype=float, copy=True)
        out[self._u[name]] = x[self._i[name]]
        return out

    def _signals(self, x, vt, u):
        p = self.params
        vc = self._get(x, "V_C", vt)
        vr, xw = x[self._i["V_R"]], x[self._i["X_W"]]
        vf = self._kw * (vr - xw)
        vi = self.vref + u - vc - vf
        vl = np.clip(vi, p["V_IMIN"], p["V_IMAX"])
        inside = ((vi > p["V_IMIN"]) & (vi < p["V_IMAX"])).astype(float)
        vll = self._get(x, "V_LL", vl)
        y = vll + self._r * (vl - vll)
        return vc, vr, xw, vf, vl, inside, vll, y

    def _output_limits(self, x: np.ndarray, ifd: np.ndarray | None
                       ) -> tuple[np.ndarray, ...]:
        """V_F, V_FMIN, V_FMAX, and where V_F is at or beyond each (module docstring)."""
        p = self.params
        if ifd is None:
            if self.stator_input:
                raise ValueError("EXST1 with K_C != 0: E_FD needs the field current")
            ifd = self._zeros
        vf = self._kw * (x[self._i["V_R"]] - x[self._i["X_W"]])
        lo, hi = p["V_RMIN"] - p["K_C"] * ifd, p["V_RMAX"] - p["K_C"] * ifd
        return vf, lo, hi, vf <= lo, vf >= hi

    def efd(self, x: np.ndarray, ifd: np.ndarray | None = None,
            stator: Sequence[np.ndarray] | None = None) -> np.ndarray:
        _, lo, hi, at_lo, at_hi = self._output_limits(x, ifd)
        return np.where(at_hi, hi, np.where(at_lo, lo, x[self._i["V_R"]]))

    def input_jacobian(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                       ifd: np.ndarray | None = None,
                       stator: Sequence[np.ndarray] | None = None) -> dict:
        """The ``stator_input`` slopes (as ESST3ABank.input_jacobian): f reads none of the
        stator inputs; E_FD reads X_ad I_fd at its output limits only."""
        _, _, _, at_lo, at_hi = self._output_limits(x, ifd)
        limited = at_lo | at_hi
        zero_f = sp.csr_matrix((self.n_states, self.n_units))
        f = {name: zero_f for name in STATOR_NAMES}
        efd = {name: self._zeros for name in STATOR_NAMES}
        efd["ifd"] = np.where(limited, -self.params["K_C"], 0.0)
        units = np.arange(self.n_units)
        efd_x = sp.csr_matrix((np.where(limited, 0.0, 1.0), (units, self._i["V_R"])),
                              shape=(self.n_units, self.n_states))
        return {"f": f, "efd": efd, "efd_x": efd_x}

    def initialize(self, efd0: np.ndarray, vt0: np.ndarray,
                   ifd0: np.ndarray | None = None,
                   stator: Sequence[np.ndarray] | None = None) -> np.ndarray:
        efd0, vt0 = self._check_init_inputs(efd0, vt0, self.n_units)
        p = self.params
        v_l0 = efd0 / p["K_A"]
        self.vref = vt0 + v_l0
        x0 = np.empty(self.n_states)
        x0[self._i["V_C"]] = vt0[self._u["V_C"]]
        x0[self._i["V_LL"]] = v_l0[self._u["V_LL"]]
        x0[self._i["V_R"]] = efd0
        x0[self._i["X_W"]] = efd0
        return x0

    def derivatives(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                    ifd: np.ndarray | None = None,
                    stator: Sequence[np.ndarray] | None = None) -> np.ndarray:
        p = self.params
        vc, vr, xw, _, vl, _, vll, y = self._signals(x, vt, u)
        dx = np.empty(self.n_states)
        uc, ul = self._u["V_C"], self._u["V_LL"]
        dx[self._i["V_C"]] = (vt[uc] - vc[uc]) / self._tr[uc]
        dx[self._i["V_LL"]] = (vl[ul] - vll[ul]) / self._tb[ul]
        dx[self._i["V_R"]] = (p["K_A"] * y - vr) / p["T_A"]
        dx[self._i["X_W"]] = (vr - xw) / p["T_F"]
        return dx

    def jacobian(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                 ifd: np.ndarray | None = None, stator: Sequence[np.ndarray] | None = None
                 ) -> tuple[sp.csr_matrix, sp.csr_matrix, sp.csr_matrix]:
        """(df/dx, df/dV_T, df/du), a fixed pattern per bank (entries may hold 0)."""
        p = self.params
        *_, inside, _, _ = self._signals(x, vt, u)
        fi = self._layout.full_index
        rows, cols, vals = [], [], []
        r_vt, c_vt, v_vt = [], [], []
        r_u, c_u, v_u = [], [], []
        for j in range(self.n_units):
            s, kw, r = inside[j], self._kw[j], self._r[j]
            i_c, i_l, i_r, i_w = (int(fi[n][j]) for n in self.STATE_ORDER)
            # V_L's slopes: V_C (or V_T), V_R, X_W, u
            dvl = {"c": -s, "r": -s * kw, "w": s * kw, "u": s}
            has_ll = i_l >= 0
            dy_dvl = r if has_ll else 1.0
            g = p["K_A"][j] / p["T_A"][j]
            targets = [(i_r, g * dy_dvl)]  # rows that see V_L: f_VR (through y), f_LL
            if has_ll:
                targets.append((i_l, 1.0 / self._tb[j]))
                rows += [i_l, i_r]
                cols += [i_l, i_l]
                vals += [-1.0 / self._tb[j], g * (1.0 - r)]
            for row, k in targets:
                rows += [row, row]
                cols += [i_r, i_w]
                vals += [k * dvl["r"], k * dvl["w"]]
                if i_c >= 0:
                    rows.append(row)
                    cols.append(i_c)
                    vals.append(k * dvl["c"])
                else:
                    r_vt.append(row)
                    c_vt.append(j)
                    v_vt.append(k * dvl["c"])
                r_u.append(row)
                c_u.append(j)
                v_u.append(k * dvl["u"])
            rows += [i_r, i_w, i_w]
            cols += [i_r, i_r, i_w]
            vals += [-1.0 / p["T_A"][j], 1.0 / p["T_F"][j], -1.0 / p["T_F"][j]]
            if i_c >= 0:
                rows += [i_c]
                cols += [i_c]
                vals += [-1.0 / self._tr[j]]
                r_vt.append(i_c)
                c_vt.append(j)
                v_vt.append(1.0 / self._tr[j])
        n, m = self.n_states, self.n_units

        def csr(r, c, v, shape):
            mat = sp.coo_matrix((v, (r, c)), shape=shape).tocsr()
            mat.sum_duplicates()
            return mat
        return csr(rows, cols, vals, (n, n)), csr(r_vt, c_vt, v_vt, (n, m)), \
            csr(r_u, c_u, v_u, (n, m))

    def _state_limits(self, ifd, vt=None):
        return {}
