"""IEEE Std 421.5-2016 AC4C excitation system, vectorized over units (see spm_sim.exciters)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from .common import (
    ExciterBankBase,
    ExciterInitError,
    _check_positive,
    _lead_lag_ratio,
    _nonwindup_active,
    _params_array,
    _Pattern,
)

# Sample data of IEEE Std 421.5-2016 [GridKit AC4C model.yaml]; T_R = 0 there too.
AC4C_DEFAULTS: dict[str, float] = {
    "T_R": 0.0, "V_IMAX": 10.0, "V_IMIN": -10.0, "T_C": 1.0, "T_B": 10.0,
    "K_A": 200.0, "T_A": 0.015, "V_RMAX": 5.64, "V_RMIN": -4.53, "K_C": 0.0,
}


class AC4CBank(ExciterBankBase):
    """IEEE 421.5-2016 AC4C without UEL/OEL gates and load compensation.

    Per unit:
      T_R dV_C/dt = V_T - V_C                              (state if T_R > 0, else V_C = V_T)
      e = clip(V_REF + u - V_C, V_IMIN, V_IMAX)            (windup: algebraic clamp)
      T_B dV_LL/dt = e - V_LL, y = V_LL + (T_C/T_B)(e - V_LL)   (state if T_B > 0, else y = e)
      T_A dE_FD/dt = K_A y - E_FD, non-windup in [V_RMIN (- K_C I_FD), V_RMAX - K_C I_FD]
    STATE_ORDER within a unit: V_C, V_LL, E_FD.
    ``kc_on_lower``: False (default) keeps the lower limit at V_RMIN as in OpenIPSL ESAC4A;
    True subtracts K_C I_FD as in PSS/E EXAC4 (ANDES). Irrelevant for the sample K_C = 0.
    I_FD is the field current on the exciter (air-gap-line) base; the limit depends on it but
    the Jacobian holds no I_FD column (the limit acts only through the freeze test).
    """

    KIND = "AC4C"
    STATE_ORDER = ("V_C", "V_LL", "E_FD")

    def __init__(self, params_list: Sequence[Mapping[str, float]], kc_on_lower: bool = False):
        p = _params_array(params_list, AC4C_DEFAULTS, self.KIND)
        self.params = p
        self.n_units = len(params_list)
        _check_positive(p, ("T_A", "K_A"), self.KIND)
        if np.any(p["V_RMIN"] > p["V_RMAX"]) or np.any(p["V_IMIN"] > p["V_IMAX"]):
            raise ValueError("AC4C: a lower limit exceeds its upper limit")
        self.kc_on_lower = kc_on_lower
        self._r = _lead_lag_ratio(p, self.KIND)
        self._tr = np.where(p["T_R"] > 0.0, p["T_R"], 1.0)
        self._tb = np.where(p["T_B"] > 0.0, p["T_B"], 1.0)
        self._zeros = np.zeros(self.n_units)
        self.vref = np.zeros(self.n_units)
        always = np.ones(self.n_units, dtype=bool)
        self._setup_layout({"V_C": p["T_R"] > 0.0, "V_LL": p["T_B"] > 0.0, "E_FD": always})
        self._build_patterns()
        self._c_const = np.zeros((9, self.n_units))  # operating-point independent entries
        self._c_const[self._C_TR_SELF] = -1.0 / self._tr
        self._c_const[self._C_TR_VT] = 1.0 / self._tr
        self._c_const[self._C_LL_SELF] = -1.0 / self._tb

    (_C_TR_SELF, _C_TR_VT, _C_LL_SELF, _C_LL_E, _C_NEG_LL_E, _C_EFD_SELF, _C_EFD_LL,
     _C_EFD_E, _C_NEG_EFD_E) = range(9)

    def _build_patterns(self) -> None:
        n, m = self.n_states, self.n_units
        px, pvt, pu = _Pattern((n, n)), _Pattern((n, m)), _Pattern((n, m))
        self._transducer_pattern(px, pvt, self._C_TR_SELF, self._C_TR_VT)
        llu, llr = self._u["V_LL"], self._i["V_LL"]
        px.add(self._C_LL_SELF, llu, llr, llr)
        self._add_vc_column((px, pvt), self._C_NEG_LL_E, llu, llr)
        pu.add(self._C_LL_E, llu, llr, llu)
        allu, ef = np.arange(m), self._i["E_FD"]
        px.add(self._C_EFD_SELF, allu, ef, ef)
        px.add(self._C_EFD_LL, llu, ef[llu], llr)
        self._add_vc_column((px, pvt), self._C_NEG_EFD_E, allu, ef)
        pu.add(self._C_EFD_E, allu, ef, allu)
        for pat in (px, pvt, pu):
            pat.finalize()
        self._px, self._pvt, self._pu = px, pvt, pu

    def efd_limits(self, ifd: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) non-windup limits of E_FD for the given field current."""
        p = self.params
        kc_ifd = p["K_C"] * self._ifd(ifd)
        lower = p["V_RMIN"] - kc_ifd if self.kc_on_lower else p["V_RMIN"]
        return lower, p["V_RMAX"] - kc_ifd

    def initialize(self, efd0: np.ndarray, vt0: np.ndarray,
                   ifd0: np.ndarray | None = None) -> np.ndarray:
        """Steady state for E_FD0, V_T0 (u = 0); sets ``vref``."""
        efd0, vt0 = self._check_init_inputs(efd0, vt0, self.n_units)
        p = self.params
        lo, hi = self.efd_limits(ifd0)
        bad = np.flatnonzero((efd0 > hi) | (efd0 < lo))
        if bad.size:
            i = int(bad[0])
            raise ExciterInitError(
                f"AC4C unit {i}: E_FD0 = V_R0 = {efd0[i]:.4g} outside its limits "
                f"[{lo[i]:.4g}, {hi[i]:.4g}] (V_RMIN, V_RMAX - K_C I_FD; units {bad.tolist()})")
        e0 = efd0 / p["K_A"]
        bad = np.flatnonzero((e0 > p["V_IMAX"]) | (e0 < p["V_IMIN"]))
        if bad.size:
            i = int(bad[0])
            raise ExciterInitError(f"AC4C unit {i}: error E_FD0/K_A = {e0[i]:.4g} outside "
                                   f"[V_IMIN, V_IMAX] (units {bad.tolist()})")
        self.vref = vt0 + e0
        x0 = np.empty(self.n_states)
        x0[self._i["V_C"]] = vt0[self._u["V_C"]]
        x0[self._i["V_LL"]] = e0[self._u["V_LL"]]
        x0[self._i["E_FD"]] = efd0
        return x0

    def _signals(self, x, vt, u):
        p = self.params
        e_raw = self.vref + u - self._vc(x, vt)
        e = np.clip(e_raw, p["V_IMIN"], p["V_IMAX"])
        y, ll = self._lead_lag(x, e)
        efd = x[self._i["E_FD"]]
        return e_raw, e, y, ll, efd

    def _raw_efd(self, y, efd, ifd):
        p = self.params
        f = (p["K_A"] * y - efd) / p["T_A"]
        lo, hi = self.efd_limits(ifd)
        return f, _nonwindup_active(efd, f, lo, hi)

    def derivatives(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                    ifd: np.ndarray | None = None) -> np.ndarray:
        """dx/dt; ifd (field current) sets the K_C I_FD limit, None = zeros."""
        _, e, y, ll, efd = self._signals(x, vt, u)
        f, act = self._raw_efd(y, efd, ifd)
        dx = np.empty(self.n_states)
        self._transducer_rows(dx, x, vt)
        self._ll_rows(dx, e, ll)
        dx[self._i["E_FD"]] = f * act
        return dx

    def jacobian_data(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                      ifd: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """CSR data of (df/dx, df/dV_T, df/du) on the patterns of ``jacobian_patterns``."""
        p = self.params
        e_raw, _, y, _, efd = self._signals(x, vt, u)
        _, act = self._raw_efd(y, efd, ifd)
        s = ((e_raw > p["V_IMIN"]) & (e_raw < p["V_IMAX"])).astype(float)  # clamp slope
        inv_tb = 1.0 / self._tb
        g = act * p["K_A"] / p["T_A"]
        c = self._c_const.copy()
        c[self._C_LL_E] = s * inv_tb
        c[self._C_NEG_LL_E] = -s * inv_tb
        c[self._C_EFD_SELF] = -act / p["T_A"]
        c[self._C_EFD_LL] = g * (1.0 - self._r)
        c[self._C_EFD_E] = g * self._r * s
        c[self._C_NEG_EFD_E] = -g * self._r * s
        return self._px.data(c), self._pvt.data(c), self._pu.data(c)

    def _state_limits(self, ifd: np.ndarray | None, vt: np.ndarray | None = None
                      ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """E_FD in [V_RMIN (- K_C I_FD), V_RMAX - K_C I_FD] (non-windup)."""
        return {"E_FD": self.efd_limits(ifd)}
