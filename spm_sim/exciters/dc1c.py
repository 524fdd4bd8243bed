"""IEEE Std 421.5-2016 DC1C excitation system, vectorized over units (see spm_sim.exciters)."""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

import numpy as np

from .common import (
    ExciterBankBase,
    ExciterInitError,
    Saturation,
    _check_positive,
    _lead_lag_ratio,
    _nonwindup_active,
    _params_array,
    _Pattern,
)

log = logging.getLogger(__name__)

# Sample data of IEEE Std 421.5-2016 [GridKit DC1C model.yaml; OpenIPSL]. K_E = 0 means
# "compute it" (self-excited). E_FDMIN is not in the sample data: -inf disables the limit.
DC1C_DEFAULTS: dict[str, float] = {
    "T_R": 0.0, "K_A": 46.0, "T_A": 0.06, "T_B": 0.0, "T_C": 0.0,
    "V_RMAX": 1.0, "V_RMIN": -0.9, "K_E": 0.0, "T_E": 0.46, "K_F": 0.1, "T_F": 1.0,
    "E_1": 3.1, "S_E1": 0.33, "E_2": 2.3, "S_E2": 0.10, "E_FDMIN": -np.inf,
}


class DC1CBank(ExciterBankBase):
    """IEEE 421.5-2016 DC1C (DC1A with E_FDMIN), without OEL/UEL/SCL and load compensation.

    Per unit:
      T_R dV_C/dt = V_T - V_C                              (state if T_R > 0, else V_C = V_T)
      V_F = (K_F/T_F) E_FD - X_F,  T_F dX_F/dt = V_F       (V_F = sK_F/(1+sT_F) · E_FD)
      e = V_REF + u - V_C - V_F
      T_B dV_LL/dt = e - V_LL, y = V_LL + (T_C/T_B)(e - V_LL)   (state if T_B > 0, else y = e)
      T_A dV_R/dt = K_A y - V_R, non-windup in [V_RMIN, V_RMAX]
      T_E dE_FD/dt = V_R - (K_E + S_E(E_FD)) E_FD, non-windup E_FD >= E_FDMIN
    STATE_ORDER within a unit: V_C, V_LL, V_R, E_FD, X_F (absent ones skipped).
    The rate feedback uses the washout state X_F so no dE_FD/dt is needed [as ANDES IEEEX1].

    ke_rule (used for units whose K_E is given as 0, at ``initialize``):
      "zero_vr": K_E = -S_E(E_FD0), so V_R0 = 0 [CIM ExcDC2A/ExcIEEEDC1A]; default.
      "psse":    K_E = V_RMAX/(10 E_FD0) - S_E(E_FD0) [OpenIPSL calculate_dc_exciter_params].
      "given":   K_E = 0 kept (ANDES's IEEEX1 and EXDC2).
    vt_limits: V_R's limits are V_T V_RMIN, V_T V_RMAX (ANDES IEEEX1), taken at the V_T
      passed in (box_limits: at the step's start).
    """

    KIND = "DC1C"
    STATE_ORDER = ("V_C", "V_LL", "V_R", "E_FD", "X_F")
    KE_RULES = ("zero_vr", "psse", "given")

    def __init__(self, params_list: Sequence[Mapping[str, float]],
                 saturation: str = "quadratic", ke_rule: str = "zero_vr",
                 vt_limits: bool = False):
        if ke_rule not in self.KE_RULES:
            raise ValueError(f"ke_rule must be one of {self.KE_RULES}, not {ke_rule!r}")
        self.vt_limits = vt_limits
        p = _params_array(params_list, DC1C_DEFAULTS, self.KIND)
        self.params = p
        self.n_units = len(params_list)
        _check_positive(p, ("T_A", "T_E", "K_A"), self.KIND)
        bad_tf = np.flatnonzero((p["T_F"] <= 0.0) & (p["K_F"] != 0.0))
        if bad_tf.size:
            raise ValueError(f"DC1C: T_F must be > 0 where K_F != 0 (units {bad_tf.tolist()})")
        if np.any(p["V_RMIN"] > p["V_RMAX"]):
            raise ValueError("DC1C: V_RMIN > V_RMAX")
        self.ke_rule = ke_rule
        self._r = _lead_lag_ratio(p, self.KIND)
        self._tr = np.where(p["T_R"] > 0.0, p["T_R"], 1.0)
        self._tb = np.where(p["T_B"] > 0.0, p["T_B"], 1.0)
        self._tf = np.where(p["T_F"] > 0.0, p["T_F"], 1.0)  # K_F = 0 there: X_F stays 0
        self._kf_tf = p["K_F"] / self._tf
        self.sat = Saturation.from_points(p["E_1"], p["S_E1"], p["E_2"], p["S_E2"], saturation)
        self.ke = p["K_E"].copy()  # effective K_E; K_E = 0 units get theirs in initialize
        self._has_efdmin = bool(np.any(np.isfinite(p["E_FDMIN"])))
        self._ones = np.ones(self.n_units)
        self._ke_computed = (p["K_E"] == 0.0) & (ke_rule != "given")
        self._zeros = np.zeros(self.n_units)
        self.vref = np.zeros(self.n_units)
        always = np.ones(self.n_units, dtype=bool)
        self._setup_layout({"V_C": p["T_R"] > 0.0, "V_LL": p["T_B"] > 0.0,
                            "V_R": always, "E_FD": always, "X_F": always})
        self._build_patterns()
        self._c_const = self._constant_coefficients()

    def _constant_coefficients(self) -> np.ndarray:
        """Jacobian coefficients that do not depend on the operating point."""
        inv_tr, inv_tb, kt = 1.0 / self._tr, 1.0 / self._tb, self._kf_tf
        c = np.zeros((17, self.n_units))
        c[self._C_TR_SELF], c[self._C_TR_VT] = -inv_tr, inv_tr
        c[self._C_LL_SELF], c[self._C_LL_E], c[self._C_NEG_LL_E] = -inv_tb, inv_tb, -inv_tb
        c[self._C_LL_EFD], c[self._C_LL_XF] = -kt * inv_tb, inv_tb
        c[self._C_XF_EFD], c[self._C_XF_SELF] = kt / self._tf, -1.0 / self._tf
        return c

    # coefficient ids (rows of the stacked coefficient array)
    (_C_TR_SELF, _C_TR_VT, _C_LL_SELF, _C_LL_E, _C_LL_EFD, _C_LL_XF, _C_VR_SELF, _C_VR_LL,
     _C_VR_E, _C_VR_EFD, _C_VR_XF, _C_EFD_VR, _C_EFD_SELF, _C_XF_EFD, _C_XF_SELF, _C_NEG_LL_E,
     _C_NEG_VR_E) = range(17)

    def _build_patterns(self) -> None:
        n, m = self.n_states, self.n_units
        px, pvt, pu = _Pattern((n, n)), _Pattern((n, m)), _Pattern((n, m))
        fi = self._layout.full_index
        self._transducer_pattern(px, pvt, self._C_TR_SELF, self._C_TR_VT)
        llu, llr = self._u["V_LL"], self._i["V_LL"]
        px.add(self._C_LL_SELF, llu, llr, llr)
        self._add_vc_column((px, pvt), self._C_NEG_LL_E, llu, llr)
        px.add(self._C_LL_EFD, llu, llr, fi["E_FD"][llu])
        px.add(self._C_LL_XF, llu, llr, fi["X_F"][llu])
        pu.add(self._C_LL_E, llu, llr, llu)
        allu, vr = np.arange(m), self._i["V_R"]
        px.add(self._C_VR_SELF, allu, vr, vr)
        px.add(self._C_VR_LL, llu, vr[llu], llr)
        self._add_vc_column((px, pvt), self._C_NEG_VR_E, allu, vr)
        px.add(self._C_VR_EFD, allu, vr, fi["E_FD"])
        px.add(self._C_VR_XF, allu, vr, fi["X_F"])
        pu.add(self._C_VR_E, allu, vr, allu)
        efd, xf = self._i["E_FD"], self._i["X_F"]
        px.add(self._C_EFD_VR, allu, efd, vr)
        px.add(self._C_EFD_SELF, allu, efd, efd)
        px.add(self._C_XF_EFD, allu, xf, efd)
        px.add(self._C_XF_SELF, allu, xf, xf)
        for pat in (px, pvt, pu):
            pat.finalize()
        self._px, self._pvt, self._pu = px, pvt, pu

    # -- initialization
    def initialize(self, efd0: np.ndarray, vt0: np.ndarray,
                   ifd0: np.ndarray | None = None) -> np.ndarray:
        """Steady state for E_FD0, V_T0 (u = 0); sets ``vref`` and the computed K_E (the
        field current ifd0 plays no part in DC1C)."""
        efd0, vt0 = self._check_init_inputs(efd0, vt0, self.n_units)
        p = self.params
        se0 = self.sat.se(efd0)
        with np.errstate(divide="ignore"):
            psse = p["V_RMAX"] / (10.0 * efd0) - se0
        ke_new = psse if self.ke_rule == "psse" else -se0
        if self.ke_rule == "psse" and np.any(self._ke_computed & (efd0 <= 0.0)):
            raise ExciterInitError("DC1C: the 'psse' K_E rule needs E_FD0 > 0")
        self.ke = np.where(self._ke_computed, ke_new, p["K_E"])
        vr0 = efd0 * (self.ke + se0)
        vr_lo, vr_hi = self._vr_limits(vt0)
        bad = np.flatnonzero((vr0 > vr_hi) | (vr0 < vr_lo))
        if bad.size:
            i = int(bad[0])
            raise ExciterInitError(
                f"DC1C unit {i}: E_FD0 = {efd0[i]:.4g} needs V_R0 = {vr0[i]:.4g} outside "
                f"[V_RMIN, V_RMAX] = [{vr_lo[i]:.4g}, {vr_hi[i]:.4g}] "
                f"(units out of range: {bad.tolist()})")
        low = np.flatnonzero(efd0 < p["E_FDMIN"])
        if low.size:
            i = int(low[0])
            raise ExciterInitError(f"DC1C unit {i}: E_FD0 = {efd0[i]:.4g} < E_FDMIN = "
                                   f"{p['E_FDMIN'][i]:.4g} (units {low.tolist()})")
        y0 = vr0 / p["K_A"]
        self.vref = vt0 + y0  # V_F0 = 0, e0 = y0
        x0 = np.empty(self.n_states)
        x0[self._i["V_C"]] = vt0[self._u["V_C"]]
        x0[self._i["V_LL"]] = y0[self._u["V_LL"]]
        x0[self._i["V_R"]] = vr0
        x0[self._i["E_FD"]] = efd0
        x0[self._i["X_F"]] = self._kf_tf * efd0
        log.debug("DC1C init: %d units, K_E %s", self.n_units, self.ke)
        return x0

    # -- right-hand side
    def _signals(self, x, vt, u):
        vc = self._vc(x, vt)
        efd, xf = x[self._i["E_FD"]], x[self._i["X_F"]]
        vf = self._kf_tf * efd - xf
        e = self.vref + u - vc - vf
        y, ll = self._lead_lag(x, e)
        return e, y, ll, efd, vf

    def _vr_limits(self, vt: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        p = self.params
        if not self.vt_limits or vt is None:
            return p["V_RMIN"], p["V_RMAX"]
        return p["V_RMIN"] * vt, p["V_RMAX"] * vt

    def _raw_vr_efd(self, x, y, efd, vt):
        p = self.params
        vr = x[self._i["V_R"]]
        f_vr = (p["K_A"] * y - vr) / p["T_A"]
        satp, dsat = self.sat.product(efd)
        f_efd = (vr - self.ke * efd - satp) / p["T_E"]
        if self.freeze_at_limits:
            act_vr = _nonwindup_active(vr, f_vr, *self._vr_limits(vt))
        else:
            act_vr = self._ones
        if self._has_efdmin and self.freeze_at_limits:
            act_efd = _nonwindup_active(efd, f_efd, p["E_FDMIN"], np.inf)
        else:
            act_efd = self._ones
        return f_vr, f_efd, act_vr, act_efd, dsat

    def derivatives(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                    ifd: np.ndarray | None = None) -> np.ndarray:
        """dx/dt (ifd unused by DC1C)."""
        e, y, ll, efd, vf = self._signals(x, vt, u)
        f_vr, f_efd, act_vr, act_efd, _ = self._raw_vr_efd(x, y, efd, vt)
        dx = np.empty(self.n_states)
        self._transducer_rows(dx, x, vt)
        self._ll_rows(dx, e, ll)
        dx[self._i["V_R"]] = f_vr * act_vr
        dx[self._i["E_FD"]] = f_efd * act_efd
        dx[self._i["X_F"]] = vf / self._tf
        return dx

    def jacobian_data(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                      ifd: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """CSR data of (df/dx, df/dV_T, df/du) on the patterns of ``jacobian_patterns``."""
        p = self.params
        _, y, _, efd, _ = self._signals(x, vt, u)
        _, _, act_vr, act_efd, dsat = self._raw_vr_efd(x, y, efd, vt)
        g = act_vr * p["K_A"] / p["T_A"]  # dV_R'/dy
        g_e = g * self._r  # dV_R'/de
        kt = self._kf_tf
        c = self._c_const.copy()
        c[self._C_VR_SELF] = -act_vr / p["T_A"]
        c[self._C_VR_LL] = g * (1.0 - self._r)
        c[self._C_VR_E] = g_e
        c[self._C_NEG_VR_E] = -g_e
        c[self._C_VR_EFD] = -g_e * kt
        c[self._C_VR_XF] = g_e
        c[self._C_EFD_VR] = act_efd / p["T_E"]
        c[self._C_EFD_SELF] = -act_efd * (self.ke + dsat) / p["T_E"]
        return self._px.data(c), self._pvt.data(c), self._pu.data(c)

    def _state_limits(self, ifd: np.ndarray | None, vt: np.ndarray | None = None
                      ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """V_R in [V_RMIN, V_RMAX] (times V_T with vt_limits), E_FD >= E_FDMIN (non-windup
        limits)."""
        p = self.params
        return {"V_R": self._vr_limits(vt),
                "E_FD": (p["E_FDMIN"], np.full(self.n_units, np.inf))}


class IEEEX1Bank(DC1CBank):
    """PSS/E IEEEX1 as ANDES 2.0 defines it (andes/models/exciter/ieeex1.py): the DC1C
    structure above with K_E used as given (0 included) and V_R limited to
    [V_T V_RMIN, V_T V_RMAX]. Parameters in the DC1C names (the dyr's TR KA TA TB TC VRMAX
    VRMIN KE TE KF1 TF1 E1 SE1 E2 SE2; its Switch is ignored, as ANDES does)."""

    KIND = "IEEEX1"
    freeze_at_limits = False

    def __init__(self, params_list: Sequence[Mapping[str, float]],
                 saturation: str = "quadratic"):
        super().__init__(params_list, saturation=saturation, ke_rule="given", vt_limits=True)


class EXDC2Bank(DC1CBank):
    """PSS/E EXDC2 as ANDES 2.0 defines it (andes/models/exciter/exdc2.py): the DC1C
    structure with K_E used as given and fixed V_R limits; its output to the field is
    ω v_p (speed in pu times E_FD, applied by the plant: ``speed_output``)."""

    KIND = "EXDC2"
    speed_output = True
    freeze_at_limits = False

    def __init__(self, params_list: Sequence[Mapping[str, float]],
                 saturation: str = "quadratic"):
        super().__init__(params_list, saturation=saturation, ke_rule="given")


class ESDC2ABank(DC1CBank):
    """PSS/E ESDC2A as ANDES 2.0 defines it (andes/models/exciter/esdc2a.py): the DC1C
    structure with K_E used as given, V_R limited to [V_T V_RMIN, V_T V_RMAX] (as IEEEX1)
    and V_RMAX = 0 read as 999 (ANDES's "0: unlimited"). ANDES leaves out PSS/E's UEL HV
    gate (its UEL input is 0), and so does this bank. Parameters in the DC1C names (the dyr's
    TR KA TA TB TC VRMAX VRMIN KE TE KF TF1 E1 SE1 E2 SE2; Switch ignored, as ANDES does);
    T_F = 0 is refused (ANDES requires T_F1 non-zero). T_R is read and left out: ANDES's
    ESDC2A builds the T_R transducer lag but its error uses the bus voltage itself
    (vi = vref - v - WF_y), and so does this bank (no V_C state)."""

    KIND = "ESDC2A"
    freeze_at_limits = False

    def __init__(self, params_list: Sequence[Mapping[str, float]],
                 saturation: str = "quadratic"):
        params = [dict(p) for p in params_list]
        for i, p in enumerate(params):
            if not float(p.get("T_F", DC1C_DEFAULTS["T_F"])) > 0.0:
                raise ValueError(f"ESDC2A unit {i}: T_F (TF1) must be > 0")
            if float(p.get("V_RMAX", DC1C_DEFAULTS["V_RMAX"])) == 0.0:
                p["V_RMAX"] = 999.0
            p["T_R"] = 0.0  # ANDES's transducer lag feeds nothing (class docstring)
        super().__init__(params, saturation=saturation, ke_rule="given", vt_limits=True)
