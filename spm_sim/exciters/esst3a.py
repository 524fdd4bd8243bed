"""PSS/E ESST3A as ANDES 2.0 defines it (andes/models/exciter/esst3a.py), vectorized over units.

Per unit (u at the summing junction, where ANDES sums a PSS's output: the stabilizer hook):
    T_R dV_C/dt = V_T - V_C                         (state if T_R > 0, else V_C = V_T)
    V_I = V_REF + u - V_C,  V_IL = clip(V_I, V_IMIN, V_IMAX)        (hard limit)
    T_B dV_LL/dt = V_IL - V_LL, y = V_LL + (T_C/T_B)(V_IL - V_LL)   (state if T_B > 0, else
                                                                     y = V_IL; T_C = 0 then)
    T_A dV_R/dt = K_A y - V_R, anti-windup [V_RMIN, V_RMAX]         (state if T_A > 0, else
                                                     V_R = clip(K_A y, V_RMIN, V_RMAX))
    V_E = |K_P e^{jθ_P} V_t + j (K_I + K_P e^{jθ_P} X_L) I_t|      (compound source)
    I_N = K_C X_ad I_fd / V_E,  F_EX = F(I_N): 1 (I_N <= 0), 1 - 0.577 I_N (<= 0.433),
          sqrt(0.75 - I_N^2) (<= 0.75), 1.732 (1 - I_N) (<= 1), 0 beyond
    V_B = min(V_E F_EX, V_BMAX),  E_FD = V_B V_M,  V_G = min(K_G E_FD, V_GMAX)
    T_M dV_M/dt = K_M (V_R - V_G) - V_M, anti-windup [V_MMIN, V_MMAX]
V_t, I_t: the unit's terminal voltage and stator current phasors (system base, generator
convention), in any common frame: ANDES's v_d + j v_q and I_d + j I_q are both rotated by
the same angle. X_ad I_fd: the machine's field current (spm_sim.genrou, ANDES's XadIfd).
E_FD depends on V_t, I_t and I_fd besides the states: the bank is a ``stator_input`` bank,
whose ``efd`` and Jacobian take them (spm_sim.spm_model chains them through the machine).
STATE_ORDER within a unit: V_C, V_LL, V_R, V_M (absent ones skipped).

Initialization (ANDES's): V_M0 = E_FD0/V_B0, V_R0 = V_M0/K_M + V_G0, y0 = V_R0/K_A,
V_REF = V_T0 + y0; a unit whose V_M0, V_R0 or y0 lies outside its limits has no steady state
and is refused naming it.

Not modelled (refused with an error naming the unit, or documented):
- the UEL input (ANDES holds it at -9999 through its HV gate: no effect) and OEL;
- T_A = 0 is taken as the algebraic V_R = clip(K_A y): ANDES keeps a state with a zero time
  constant, whose trapezoid row reads f_{n+1} = -f_n; from a steady start and an input that
  only states drive (as here) that holds f = 0, the same V_R;
- T_M <= 0, K_M <= 0, K_A <= 0, T_B = 0 with T_C != 0, negative time constants: refused.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import scipy.sparse as sp

from .common import ExciterBankBase, ExciterInitError, _Layout, _params_array

ESST3A_DEFAULTS: dict[str, float] = {  # ANDES's defaults
    "T_R": 0.01, "V_IMAX": 0.8, "V_IMIN": -0.1, "K_M": 500.0, "T_C": 3.0, "T_B": 15.0,
    "K_A": 50.0, "T_A": 0.1, "V_RMAX": 8.0, "V_RMIN": 0.0, "K_G": 1.0, "K_P": 4.0,
    "K_I": 0.1, "V_BMAX": 18.0, "K_C": 0.1, "X_L": 0.01, "V_GMAX": 4.0, "THETA_P": 0.0,
    "T_M": 0.1, "V_MMAX": 1.0, "V_MMIN": 0.1,
}
STATOR_NAMES = ("vr", "vi", "ir", "ii", "ifd")  # the inputs besides the states, V_T and u


def fex(i_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ANDES's piecewise rectifier loading factor F_EX(I_N) and its slope."""
    root = np.sqrt(np.maximum(0.75 - i_n * i_n, 1e-300))
    conds = [i_n <= 0.0, i_n <= 0.433, i_n <= 0.75, i_n <= 1.0]
    val = np.select(conds, [1.0, 1.0 - 0.577 * i_n, root, 1.732 * (1.0 - i_n)], 0.0)
    slope = np.select(conds, [0.0, -0.577, -i_n / root, -1.732], 0.0)
    return val, slope


class _Entries:
    """COO triplets gathered per coefficient array, then one CSR (duplicates summed)."""

    def __init__(self) -> None:
        self.r: list[np.ndarray] = []
        self.c: list[np.ndarray] = []
        self.v: list[np.ndarray] = []

    def add(self, rows: np.ndarray, cols: np.ndarray, vals, mask: np.ndarray) -> None:
        vals = np.broadcast_to(np.asarray(vals, dtype=float), mask.shape)
        self.r.append(np.asarray(rows)[mask])
        self.c.append(np.asarray(cols)[mask])
        self.v.append(vals[mask])

    def csr(self, shape: tuple[int, int]) -> sp.csr_matrix:
        if not self.r:
            return sp.csr_matrix(shape)
        mat = sp.coo_matrix((np.concatenate(self.v), (np.concatenate(self.r),
                                                      np.concatenate(self.c))), shape=shape)
        return mat.tocsr()


class ESST3ABank(ExciterBankBase):
    """ESST3A units (module docstring)."""

    KIND = "ESST3A"
    STATE_ORDER = ("V_C", "V_LL", "V_R", "V_M")
    freeze_at_limits = False  # ANDES's AntiWindup: limits by the trapezoid target
    stator_input = True  # E_FD and f depend on V_t, I_t, I_fd (module docstring)

    def __init__(self, params_list: Sequence[Mapping[str, float]]):
        p = _params_array(params_list, ESST3A_DEFAULTS, self.KIND)
        self.params = p
        self.n_units = len(params_list)
        self._check(p)
        has_ll, has_vr = p["T_B"] > 0.0, p["T_A"] > 0.0
        self._r = np.where(has_ll, p["T_C"] / np.where(has_ll, p["T_B"], 1.0), 1.0)
        self._tr = np.where(p["T_R"] > 0.0, p["T_R"], 1.0)
        self._tb = np.where(has_ll, p["T_B"], 1.0)
        self._ta = np.where(has_vr, p["T_A"], 1.0)
        kpc = p["K_P"] * np.exp(1j * np.radians(p["THETA_P"]))
        self._cv = kpc  # V_E = |c_v V_t + c_i I_t|
        self._ci = 1j * (p["K_I"] + kpc * p["X_L"])
        self._zeros = np.zeros(self.n_units)
        self.vref = np.zeros(self.n_units)
        always = np.ones(self.n_units, dtype=bool)
        self._layout = _Layout(self.STATE_ORDER, {"V_C": p["T_R"] > 0.0, "V_LL": has_ll,
                                                  "V_R": has_vr, "V_M": always})
        self.n_states = self._layout.n_states
        self.state_offsets = self._layout.offsets
        self.state_names = self._layout.names
        self._i = self._layout.index
        self._u = self._layout.units
        self._fi = self._layout.full_index
        self._has = {n: self._fi[n] >= 0 for n in self.STATE_ORDER}
        # the V_M pattern; E_FD = V_B V_M is point-dependent: efd_jacobian
        self.defd_dx = sp.csr_matrix((np.ones(self.n_units),
                                      (np.arange(self.n_units), self._i["V_M"])),
                                     shape=(self.n_units, self.n_states))

    def _check(self, p: Mapping[str, np.ndarray]) -> None:
        def refuse(bad: np.ndarray, what: str) -> None:
            units = np.flatnonzero(bad)
            if units.size:
                raise ValueError(f"ESST3A unit {int(units[0])}: {what} (units "
                                 f"{units.tolist()})")
        refuse(~(p["T_M"] > 0.0), "T_M must be > 0 (V_M is a lag state in ANDES's form)")
        refuse(~(p["K_M"] > 0.0), "K_M must be > 0 (V_R0 = V_M0/K_M + V_G0)")
        refuse(~(p["K_A"] > 0.0), "K_A must be > 0 (V_REF = V_T0 + V_R0/K_A)")
        refuse((p["T_B"] <= 0.0) & (p["T_C"] != 0.0), "T_B = 0 with T_C != 0 is improper")
        refuse((p["T_R"] < 0.0) | (p["T_B"] < 0.0) | (p["T_A"] < 0.0),
               "negative time constant")
        refuse(p["V_MMIN"] > p["V_MMAX"], "V_MMIN > V_MMAX")
        refuse(p["V_RMIN"] > p["V_RMAX"], "V_RMIN > V_RMAX")

    # -- the algebraic chain
    def _get(self, x: np.ndarray, name: str, fill: np.ndarray) -> np.ndarray:
        out = np.array(fill, dtype=float, copy=True)
        out[self._u[name]] = x[self._i[name]]
        return out

    def _source(self, stator: Sequence[np.ndarray], ifd: np.ndarray) -> dict[str, np.ndarray]:
        """V_E, I_N, F_EX, V_B and their slopes w.r.t. V_r, V_i, I_r, I_i, I_fd."""
        p = self.params
        vr, vi, ir, ii = (np.asarray(s, dtype=float) for s in stator)
        w = self._cv * (vr + 1j * vi) + self._ci * (ir + 1j * ii)
        ve = np.abs(w)
        ve_ = np.where(ve > 0.0, ve, 1.0)
        wc = np.conj(w) / ve_
        d_ve = {"vr": (wc * self._cv).real, "vi": (wc * 1j * self._cv).real,
                "ir": (wc * self._ci).real, "ii": (wc * 1j * self._ci).real}
        i_n = p["K_C"] * ifd / ve_
        f, df = fex(i_n)
        prod = ve * f
        s_b = (prod < p["V_BMAX"]).astype(float)
        vb = np.minimum(prod, p["V_BMAX"])
        dvb_dve = s_b * (f - i_n * df)
        d_vb = {k: dvb_dve * v for k, v in d_ve.items()}
        d_vb["ifd"] = s_b * p["K_C"] * df
        return {"ve": ve, "i_n": i_n, "fex": f, "vb": vb, "d_vb": d_vb}

    def _signals(self, x, vt, u, ifd, stator):
        p = self.params
        vc = self._get(x, "V_C", vt)
        vi = self.vref + u - vc
        vil = np.clip(vi, p["V_IMIN"], p["V_IMAX"])
        s_i = ((vi > p["V_IMIN"]) & (vi < p["V_IMAX"])).astype(float)
        vll = self._get(x, "V_LL", vil)
        y = vll + self._r * (vil - vll)
        ka_y = p["K_A"] * y
        vr = self._get(x, "V_R", np.clip(ka_y, p["V_RMIN"], p["V_RMAX"]))
        s_r = np.where(self._has["V_R"], 1.0,
                       ((ka_y > p["V_RMIN"]) & (ka_y < p["V_RMAX"])).astype(float))
        src = self._source(stator, self._ifd(ifd))
        vm = x[self._i["V_M"]]
        efd = src["vb"] * vm
        kg_e = p["K_G"] * efd
        s_g = (kg_e < p["V_GMAX"]).astype(float)
        vg = np.minimum(kg_e, p["V_GMAX"])
        return {"vc": vc, "vil": vil, "s_i": s_i, "vll": vll, "y": y, "vr": vr, "s_r": s_r,
                "vm": vm, "efd": efd, "vg": vg, "s_g": s_g, **src}

    # -- interface
    def efd(self, x: np.ndarray, ifd: np.ndarray | None = None,
            stator: Sequence[np.ndarray] | None = None) -> np.ndarray:
        """E_FD = V_B V_M per unit (V_B from the stator quantities and I_fd)."""
        if stator is None:
            raise ValueError("ESST3A: E_FD needs the terminal voltage and current (stator)")
        return self._source(stator, self._ifd(ifd))["vb"] * x[self._i["V_M"]]

    def initialize(self, efd0: np.ndarray, vt0: np.ndarray, ifd0: np.ndarray | None = None,
                   stator: Sequence[np.ndarray] | None = None) -> np.ndarray:
        """Steady state at E_FD0, V_T0, I_fd0 and the stator phasors (module docstring)."""
        if stator is None:
            raise ValueError("ESST3A: initialization needs the terminal voltage and current")
        efd0, vt0 = self._check_init_inputs(efd0, vt0, self.n_units)
        p = self.params
        src = self._source(stator, self._ifd(ifd0 if ifd0 is not None else efd0))
        vb0 = src["vb"]
        self._refuse_init(~(vb0 > 0.0), "V_B0 = {:.4g} (no source voltage)", vb0)
        vm0 = efd0 / np.where(vb0 > 0.0, vb0, 1.0)
        self._refuse_init((vm0 < p["V_MMIN"]) | (vm0 > p["V_MMAX"]),
                          "V_M0 = {:.4g} outside [V_MMIN, V_MMAX]", vm0)
        vr0 = vm0 / p["K_M"] + np.minimum(p["K_G"] * efd0, p["V_GMAX"])
        self._refuse_init((vr0 < p["V_RMIN"]) | (vr0 > p["V_RMAX"]),
                          "V_R0 = {:.4g} outside [V_RMIN, V_RMAX]", vr0)
        y0 = vr0 / p["K_A"]
        self._refuse_init((y0 <= p["V_IMIN"]) | (y0 >= p["V_IMAX"]),
                          "the error V_R0/K_A = {:.4g} at or beyond [V_IMIN, V_IMAX]", y0)
        self.vref = vt0 + y0
        x0 = np.empty(self.n_states)
        x0[self._i["V_C"]] = vt0[self._u["V_C"]]
        x0[self._i["V_LL"]] = y0[self._u["V_LL"]]
        x0[self._i["V_R"]] = vr0[self._u["V_R"]]
        x0[self._i["V_M"]] = vm0
        return x0

    def _refuse_init(self, bad: np.ndarray, what: str, values: np.ndarray) -> None:
        units = np.flatnonzero(bad)
        if units.size:
            i = int(units[0])
            raise ExciterInitError(f"ESST3A unit {i}: {what.format(values[i])} "
                                   f"(units {units.tolist()})")

    def derivatives(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                    ifd: np.ndarray | None = None,
                    stator: Sequence[np.ndarray] | None = None) -> np.ndarray:
        p = self.params
        s = self._signals(x, vt, u, ifd, stator)
        dx = np.empty(self.n_states)
        uc, ul, ur = self._u["V_C"], self._u["V_LL"], self._u["V_R"]
        dx[self._i["V_C"]] = (vt[uc] - s["vc"][uc]) / self._tr[uc]
        dx[self._i["V_LL"]] = (s["vil"][ul] - s["vll"][ul]) / self._tb[ul]
        dx[self._i["V_R"]] = (p["K_A"][ur] * s["y"][ur] - s["vr"][ur]) / self._ta[ur]
        dx[self._i["V_M"]] = (p["K_M"] * (s["vr"] - s["vg"]) - s["vm"]) / p["T_M"]
        return dx

    def jacobian(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                 ifd: np.ndarray | None = None, stator: Sequence[np.ndarray] | None = None
                 ) -> tuple[sp.csr_matrix, sp.csr_matrix, sp.csr_matrix]:
        """(df/dx, df/dV_T, df/du) at the point (the stator inputs: ``input_jacobian``)."""
        p = self.params
        s = self._signals(x, vt, u, ifd, stator)
        fi, has = self._fi, self._has
        jx, jvt, ju = _Entries(), _Entries(), _Entries()
        units = np.arange(self.n_units)
        i_c, i_l, i_r, i_m = (fi[n] for n in self.STATE_ORDER)
        one = np.ones(self.n_units, dtype=bool)
        jx.add(i_c, i_c, -1.0 / self._tr, has["V_C"])
        jvt.add(i_c, units, 1.0 / self._tr, has["V_C"])
        # rows that read V_IL: V_LL (directly), V_R (through y, a state), V_M (through y and
        # an algebraic V_R); V_IL moves with -V_C and u (slope s_i inside its limits)
        dy_dil = np.where(has["V_LL"], self._r, 1.0)
        k_m = p["K_M"] / p["T_M"]
        g_r = p["K_A"] / self._ta  # dV_R'/dy
        g_m = k_m * p["K_A"] * s["s_r"]  # dV_M'/dy with V_R = clip(K_A y)
        for row, g, mask in ((i_r, g_r, has["V_R"]), (i_m, g_m, ~has["V_R"])):
            k_il = g * dy_dil * s["s_i"]
            self._vc_column(jx, jvt, row, -k_il, mask)
            ju.add(row, units, k_il, mask)
            jx.add(row, i_l, g * (1.0 - self._r), mask & has["V_LL"])
        k_ll = s["s_i"] / self._tb
        self._vc_column(jx, jvt, i_l, -k_ll, has["V_LL"])
        ju.add(i_l, units, k_ll, has["V_LL"])
        jx.add(i_l, i_l, -1.0 / self._tb, has["V_LL"])
        jx.add(i_r, i_r, -1.0 / self._ta, has["V_R"])
        jx.add(i_m, i_r, k_m, has["V_R"])
        jx.add(i_m, i_m, -(1.0 + p["K_M"] * p["K_G"] * s["s_g"] * s["vb"]) / p["T_M"], one)
        shape = (self.n_states, self.n_units)
        return jx.csr((self.n_states, self.n_states)), jvt.csr(shape), ju.csr(shape)

    def _vc_column(self, jx: _Entries, jvt: _Entries, row: np.ndarray, val: np.ndarray,
                   mask: np.ndarray) -> None:
        """Entry d(row)/d(V_C): the V_C state where T_R > 0, else the V_T column."""
        jx.add(row, self._fi["V_C"], val, mask & self._has["V_C"])
        jvt.add(row, np.arange(self.n_units), val, mask & ~self._has["V_C"])

    def input_jacobian(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                       ifd: np.ndarray | None = None,
                       stator: Sequence[np.ndarray] | None = None) -> dict:
        """Slopes w.r.t. the stator inputs (STATOR_NAMES): ``"f"``: name -> df/d(input)
        (n_states × n_units CSR), ``"efd"``: name -> dE_FD/d(input) per unit, and
        ``"efd_x"``: dE_FD/dx (n_units × n_states CSR)."""
        p = self.params
        s = self._signals(x, vt, u, ifd, stator)
        vm = s["vm"]
        units = np.arange(self.n_units)
        k_vb = -p["K_M"] * p["K_G"] * s["s_g"] * vm / p["T_M"]  # dV_M'/dV_B
        f, efd = {}, {}
        for name in STATOR_NAMES:
            dvb = s["d_vb"][name]
            f[name] = sp.csr_matrix((k_vb * dvb, (self._i["V_M"], units)),
                                    shape=(self.n_states, self.n_units))
            efd[name] = vm * dvb
        efd_x = sp.csr_matrix((s["vb"], (units, self._i["V_M"])),
                              shape=(self.n_units, self.n_states))
        return {"f": f, "efd": efd, "efd_x": efd_x}

    def _state_limits(self, ifd, vt=None):
        p = self.params
        return {"V_R": (p["V_RMIN"][self._u["V_R"]], p["V_RMAX"][self._u["V_R"]]),
                "V_M": (p["V_MMIN"], p["V_MMAX"])}
