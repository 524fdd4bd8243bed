"""IEEE Std 421.5-2016 DC1C and AC4C excitation-system models, vectorized over units.

Each bank holds every unit of one exciter type. States are stacked **unit-major**: unit 0's
states, then unit 1's, ...; within a unit they appear in the bank's canonical order
(``DC1CBank.STATE_ORDER``, ``AC4CBank.STATE_ORDER``) with the states a zero time constant removes
left out. ``state_offsets[i]:state_offsets[i+1]`` are unit i's states, ``state_names[i]`` their
names, ``state_index(i, name)`` one global index.

``make_exciter_bank(kind, params_list, **options)`` builds one bank; ``CompositeExciterBank``
puts several kinds behind the same interface with unit-indexed arrays in machine order.

Inputs per unit: terminal voltage V_T (pu), supplementary signal u at the AVR summing junction
(error = V_REF + u - V_C, paper Remark 4) and field current I_FD (AC4C's K_C term only).
Output: E_FD in exciter per unit, the same E_FD as in the machine equation
T'_d0 dE'_q/dt = -E_q + E_FD.

Limits.
- Non-windup limits (DC1C V_R in [V_RMIN, V_RMAX], DC1C E_FD >= E_FDMIN, AC4C E_FD in
  [V_RMIN, V_RMAX - K_C I_FD]): inside ``derivatives`` a state at or beyond a limit whose raw
  derivative pushes further out gets derivative 0, and ``jacobian`` zeroes that state's row under
  the same test, so the two are consistent. ``clamp`` puts the states back inside the limits;
  the simulator calls it after each accepted step. The state leaves the limit as soon as its
  raw derivative points inward.
- When the freeze test is evaluated (``limit_mode``):
  "dynamic" (default, the project's contract): at every derivatives/jacobian call, from the
  x, V_T, u passed in. Caveat for implicit steps: when a state reaches its limit within a
  step, the plain trapezoid equations can have no solution under this rule (frozen: the step
  ends short of the limit; free: beyond it) and Newton cycles; seen at h = 10 ms for AC4C
  reaching V_RMIN and DC1C reaching V_RMAX. A solver that replaces the rows of states at a
  limit by x_i = limit (their Jacobian rows are zero here) avoids it.
  "latched": the flags are set by ``latch_limits(x, vt, u, ifd)`` at the start of each step,
  from the accepted (clamped) state and the inputs held over the step, and held during the
  step, so the step equations are smooth and Newton converges (2-3 iterations through limit
  entries and exits in the tests). A limit is entered at the step where ``clamp`` cuts the
  state and left at the first step whose start sees the raw derivative point inward.
  Solver loop per step: latch_limits(x, vt, u, ifd); Newton; x = clamp(x_new, ifd).
  Without latch_limits calls nothing is frozen and the limits act through clamp alone.
- Windup (plain) limit: AC4C's error clamp to [V_IMIN, V_IMAX] is algebraic; its slope (and so
  the Jacobian through it) is 0 while clamped.

Zero time constants: T_R = 0 removes the transducer state (V_C = V_T); T_B = 0 removes the
lead-lag state (gain 1; then T_C must be 0 too). T_A, T_E (DC1C) must be > 0; T_F must be > 0
unless K_F = 0.

Sources (the standard itself was not read; these are public transcriptions of it):
- sample data: ORNL GridKit GridKit/Model/PhasorDynamics/Exciter/DC1C/model.yaml and
  AC4C/model.yaml (IEEE 421.5-2016 typical values);
- DC1C block structure (lead-lag on e - V_F, non-windup V_R limit, exciter integrator with
  lower limit E_FDMIN, rate feedback sK_F/(1+sT_F) from E_FD, V_REF = V_T0 + V_R0/K_A): RTE
  Dynawo .../VoltageRegulators/Standard/Dc1c.mo ("IEEE excitation system type DC1C");
- AC4C block structure (input limiter, gates, lead-lag, K_A/(1+sT_A) with a non-windup output
  limit): Dynawo-based Ac4c.mo (gautierbureau/dynawo fork, "AC4C model (2016 standard)");
  the K_C I_FD term on the limits: ANDES andes/models/exciter/exac4.py (PSS/E EXAC4, both
  limits, applied there as a plain clip of the output);
- quadratic saturation: OpenIPSL NonElectrical/Functions/SE.mo (PSS/E form);
- K_E rule: CIM ExcDC2A / ExcIEEEDC1A ("if K_E is entered as zero, the model calculates an
  effective K_E such that the initial V_R is zero"); option: OpenIPSL
  calculate_dc_exciter_params.mo (PSS/E PAGV2 15.2.4).
See shared/docs/model-data-notes.md. UEL/OEL/SCL inputs, load compensation (R_C, X_C) and
V_T-scaled limits are not modelled.
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

log = logging.getLogger(__name__)

# Sample data of IEEE Std 421.5-2016 [GridKit DC1C model.yaml; OpenIPSL]. K_E = 0 means
# "compute it" (self-excited). E_FDMIN is not in the sample data: -inf disables the limit.
DC1C_DEFAULTS: dict[str, float] = {
    "T_R": 0.0, "K_A": 46.0, "T_A": 0.06, "T_B": 0.0, "T_C": 0.0,
    "V_RMAX": 1.0, "V_RMIN": -0.9, "K_E": 0.0, "T_E": 0.46, "K_F": 0.1, "T_F": 1.0,
    "E_1": 3.1, "S_E1": 0.33, "E_2": 2.3, "S_E2": 0.10, "E_FDMIN": -np.inf,
}

# Sample data of IEEE Std 421.5-2016 [GridKit AC4C model.yaml]; T_R = 0 there too.
AC4C_DEFAULTS: dict[str, float] = {
    "T_R": 0.0, "V_IMAX": 10.0, "V_IMIN": -10.0, "T_C": 1.0, "T_B": 10.0,
    "K_A": 200.0, "T_A": 0.015, "V_RMAX": 5.64, "V_RMIN": -4.53, "K_C": 0.0,
}


LIMIT_MODES = ("dynamic", "latched")


class ExciterInitError(ValueError):
    """E_FD0 (or the error it needs) lies outside a unit's limits."""


# ----------------------------------------------------------------------------- saturation
@dataclass(frozen=True)
class Saturation:
    """Exciter saturation S_E(E) through (E_1, S_E1), (E_2, S_E2), vectorized over units.

    ``kind == "quadratic"`` (PSS/E, OpenIPSL SE.mo): S_E = B (E - A)^2 / E for E > A, else 0.
    ``kind == "exponential"``: S_E = A exp(B E). Units with S_E1 = 0 (or S_E2 = 0 for the
    quadratic form) have no saturation.
    """

    kind: str
    a: np.ndarray  # A of the chosen form
    b: np.ndarray  # B of the chosen form

    @classmethod
    def from_points(cls, e1, se1, e2, se2, kind: str = "quadratic") -> Saturation:
        e1, se1, e2, se2 = (np.asarray(v, dtype=float) for v in (e1, se1, e2, se2))
        off = (se1 <= 0.0) | (se2 <= 0.0) | (e1 == e2)
        s1 = np.where(off, 1.0, se1)
        s2 = np.where(off, 1.0, se2)
        d = np.where(off, 1.0, e1 - e2)
        if kind == "quadratic":
            ratio = np.sqrt(s1 * e1 / (s2 * e2))
            ratio = np.where(ratio == 1.0, 1.0 + 1e-12, ratio)
            a = np.where(off, np.inf, e2 - d / (ratio - 1.0))  # off: E > A never holds
            b = np.where(off, 0.0, s2 * e2 * (ratio - 1.0) ** 2 / d**2)
        elif kind == "exponential":
            b = np.log(s1 / s2) / d
            a = np.where(off, 0.0, s1 * np.exp(-b * e1))
        else:
            raise ValueError(f"saturation kind must be 'quadratic' or 'exponential', not {kind!r}")
        return cls(kind, a, b)

    def se(self, e: np.ndarray) -> np.ndarray:
        """S_E(E) (0 at E = 0 for the quadratic form)."""
        e = np.asarray(e, dtype=float)
        if self.kind == "exponential":
            return self.a * np.exp(self.b * e)
        prod, _ = self.product(e)
        return np.where(e > 0.0, prod / np.where(e > 0.0, e, 1.0), 0.0)

    def product(self, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(E·S_E(E), d(E·S_E)/dE): the term in the exciter equation and its slope."""
        if self.kind == "quadratic":
            over = np.maximum(e - self.a, 0.0)  # 0 below A: C1 at E = A
            return self.b * over * over, 2.0 * self.b * over
        g = self.a * np.exp(self.b * e)
        return g * e, g * (1.0 + self.b * e)


# ----------------------------------------------------------------------------- structure
class _Layout:
    """Unit-major state layout with per-unit optional states."""

    def __init__(self, order: Sequence[str], present: Mapping[str, np.ndarray]):
        n_units = len(next(iter(present.values())))
        counts = np.zeros(n_units, dtype=int)
        for name in order:
            counts += present[name].astype(int)
        self.offsets = np.concatenate([[0], np.cumsum(counts)])
        self.n_states = int(self.offsets[-1])
        self.units: dict[str, np.ndarray] = {}  # units having the state
        self.index: dict[str, np.ndarray] = {}  # their global state indices
        self.full_index: dict[str, np.ndarray] = {}  # per unit, -1 when absent
        pos = self.offsets[:-1].copy()
        for name in order:
            has = present[name].astype(bool)
            self.units[name] = np.flatnonzero(has)
            self.index[name] = pos[has].copy()
            full = np.full(n_units, -1)
            full[has] = pos[has]
            self.full_index[name] = full
            pos = pos + has
        self.names = [tuple(nm for nm in order if present[nm][i]) for i in range(n_units)]


class _Pattern:
    """Constant sparsity pattern whose values are gathered from per-unit coefficient rows.

    Each entry group is (coefficient id, units, rows, cols); at call time the caller stacks
    the coefficient arrays (n_coef × n_units) and one fancy index yields CSR data directly.
    """

    def __init__(self, shape: tuple[int, int]):
        self.shape = shape
        self._coef: list[np.ndarray] = []
        self._unit: list[np.ndarray] = []
        self._row: list[np.ndarray] = []
        self._col: list[np.ndarray] = []

    def add(self, coef: int, units: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> None:
        self._coef.append(np.full(len(units), coef))
        self._unit.append(np.asarray(units, dtype=int))
        self._row.append(np.asarray(rows, dtype=int))
        self._col.append(np.asarray(cols, dtype=int))

    def finalize(self) -> None:
        parts = (self._coef, self._unit, self._row, self._col)
        coef, unit, row, col = (np.concatenate(q) if q else np.zeros(0, dtype=int) for q in parts)
        order = np.lexsort((col, row))
        row, col = row[order], col[order]
        if len(row) > 1 and np.any((np.diff(row) == 0) & (np.diff(col) == 0)):
            raise AssertionError("duplicate Jacobian entry in the exciter pattern")
        self.gather = (coef[order], unit[order])
        self.indices = col.astype(np.int32)
        self.indptr = np.searchsorted(row, np.arange(self.shape[0] + 1)).astype(np.int32)
        self._template = sp.csr_matrix((np.zeros(len(col)), self.indices, self.indptr),
                                       shape=self.shape)

    def data(self, coefs: np.ndarray) -> np.ndarray:
        return coefs[self.gather]

    def matrix(self, data: np.ndarray) -> sp.csr_matrix:
        return _csr_like(self._template, data)


def _csr_like(template: sp.csr_matrix, data: np.ndarray) -> sp.csr_matrix:
    """New CSR matrix on template's (sorted, duplicate-free) pattern with the given data.

    A shallow copy with fresh index arrays: ~4 µs instead of ~11 µs for the checked
    constructor, which matters at three matrices per Newton iteration. The caller owns
    every array of the result.
    """
    m = copy.copy(template)
    m.data = data
    m.indices = template.indices.copy()
    m.indptr = template.indptr.copy()
    return m


def _params_array(params_list: Sequence[Mapping[str, float]], defaults: Mapping[str, float],
                  kind: str) -> dict[str, np.ndarray]:
    """Per-unit parameter arrays, defaults filled in; unknown names are an error."""
    out = {k: np.empty(len(params_list)) for k in defaults}
    for i, p in enumerate(params_list):
        unknown = set(p) - set(defaults)
        if unknown:
            raise ValueError(f"{kind} unit {i}: unknown parameter(s) {sorted(unknown)}")
        for k, v in defaults.items():
            out[k][i] = float(p.get(k, v))
    return out


def _check_positive(p: Mapping[str, np.ndarray], names: Sequence[str], kind: str) -> None:
    for name in names:
        bad = np.flatnonzero(~(p[name] > 0.0))
        if bad.size:
            raise ValueError(f"{kind}: {name} must be > 0 (units {bad.tolist()})")


def _lead_lag_ratio(p: Mapping[str, np.ndarray], kind: str) -> np.ndarray:
    """T_C/T_B where T_B > 0; T_B = 0 needs T_C = 0 (gain 1, no state)."""
    tb, tc = p["T_B"], p["T_C"]
    bad = np.flatnonzero((tb <= 0.0) & (tc != 0.0))
    if bad.size:
        raise ValueError(f"{kind}: T_B = 0 with T_C != 0 is improper (units {bad.tolist()})")
    if np.any(tb < 0.0) or np.any(p["T_R"] < 0.0):
        raise ValueError(f"{kind}: negative time constant")
    return np.where(tb > 0.0, tc / np.where(tb > 0.0, tb, 1.0), 1.0)


def _nonwindup_active(xs: np.ndarray, f: np.ndarray, lo: np.ndarray, hi: np.ndarray
                      ) -> np.ndarray:
    """1.0 where the state may move, 0.0 where it sits at a limit and f pushes outward."""
    frozen = ((xs >= hi) & (f > 0.0)) | ((xs <= lo) & (f < 0.0))
    return np.where(frozen, 0.0, 1.0)


# ----------------------------------------------------------------------------- base
class _ExciterBankBase:
    """Shared plumbing: layout, transducer, lead-lag, Jacobian assembly, clamp."""

    KIND = ""
    STATE_ORDER: tuple[str, ...] = ()
    LIMITED_STATES: tuple[str, ...] = ()  # states with a non-windup limit

    n_units: int
    n_states: int
    vref: np.ndarray

    def _setup_layout(self, present: Mapping[str, np.ndarray]) -> None:
        self._layout = _Layout(self.STATE_ORDER, present)
        self.n_states = self._layout.n_states
        self.state_offsets = self._layout.offsets
        self.state_names: list[tuple[str, ...]] = self._layout.names
        self._i = self._layout.index
        self._u = self._layout.units
        efd_idx = self._i["E_FD"]
        self.defd_dx = sp.csr_matrix(
            (np.ones(self.n_units), (np.arange(self.n_units), efd_idx)),
            shape=(self.n_units, self.n_states))

    def _set_limit_mode(self, mode: str) -> None:
        if mode not in LIMIT_MODES:
            raise ValueError(f"limit_mode must be one of {LIMIT_MODES}, not {mode!r}")
        self.limit_mode = mode
        self._latched = {name: np.ones(self.n_units) for name in self.LIMITED_STATES}

    def state_index(self, unit: int, name: str) -> int:
        """Global index of state ``name`` of unit ``unit`` (KeyError if the unit lacks it)."""
        idx = int(self._layout.full_index[name][unit])
        if idx < 0:
            raise KeyError(f"{self.KIND} unit {unit} has no state {name}")
        return idx

    def efd(self, x: np.ndarray) -> np.ndarray:
        """E_FD per unit."""
        return x[self._i["E_FD"]]

    # The empty-subset shortcuts below skip numpy calls that do nothing (sample data have
    # T_R = 0 everywhere): a few µs per call in the Newton loop.
    def _vc(self, x: np.ndarray, vt: np.ndarray) -> np.ndarray:
        if not self._u["V_C"].size:
            return np.asarray(vt, dtype=float)
        vc = np.array(vt, dtype=float, copy=True)
        vc[self._u["V_C"]] = x[self._i["V_C"]]
        return vc

    def _lead_lag(self, x: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lead-lag output y per unit and the lead-lag state per unit (= e where absent)."""
        if not self._u["V_LL"].size:
            return e, e
        ll = e.copy()
        ll[self._u["V_LL"]] = x[self._i["V_LL"]]
        return ll + self._r * (e - ll), ll

    def _transducer_rows(self, dx: np.ndarray, x: np.ndarray, vt: np.ndarray) -> None:
        units = self._u["V_C"]
        if units.size:
            dx[self._i["V_C"]] = (vt[units] - x[self._i["V_C"]]) / self._tr[units]

    def _ll_rows(self, dx: np.ndarray, e: np.ndarray, ll: np.ndarray) -> None:
        units = self._u["V_LL"]
        if units.size:
            dx[self._i["V_LL"]] = (e[units] - ll[units]) / self._tb[units]

    def _add_vc_column(self, pats: tuple[_Pattern, _Pattern], coef: int, units: np.ndarray,
                       rows: np.ndarray) -> None:
        """Entry d(row)/d(V_C): a state column where T_R > 0, else a V_T column."""
        has_tr = self._layout.full_index["V_C"][units] >= 0
        pats[0].add(coef, units[has_tr], rows[has_tr],
                    self._layout.full_index["V_C"][units[has_tr]])
        pats[1].add(coef, units[~has_tr], rows[~has_tr], units[~has_tr])

    def _transducer_pattern(self, px: _Pattern, pvt: _Pattern, c_self: int, c_vt: int) -> None:
        units, rows = self._u["V_C"], self._i["V_C"]
        px.add(c_self, units, rows, rows)
        pvt.add(c_vt, units, rows, units)

    def jacobian(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray, ifd: np.ndarray | None = None
                 ) -> tuple[sp.csr_matrix, sp.csr_matrix, sp.csr_matrix]:
        """(df/dx n_states×n_states, df/dV_T n_states×n_units, df/du n_states×n_units), CSR.

        The sparsity patterns are constant across calls (entries may hold 0.0).
        """
        dx, dvt, du = self.jacobian_data(x, vt, u, ifd)
        return self._px.matrix(dx), self._pvt.matrix(dvt), self._pu.matrix(du)

    def jacobian_patterns(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """CSR (indices, indptr) of df/dx, df/dV_T, df/du, matching ``jacobian_data``."""
        return tuple((p.indices, p.indptr) for p in (self._px, self._pvt, self._pu))

    def jacobian_data(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                      ifd: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _ifd(self, ifd: np.ndarray | None) -> np.ndarray:
        return self._zeros if ifd is None else np.asarray(ifd, dtype=float)

    @staticmethod
    def _check_init_inputs(efd0, vt0, n: int) -> tuple[np.ndarray, np.ndarray]:
        efd0 = np.broadcast_to(np.asarray(efd0, dtype=float), (n,)).copy()
        vt0 = np.broadcast_to(np.asarray(vt0, dtype=float), (n,)).copy()
        return efd0, vt0


# ----------------------------------------------------------------------------- DC1C
class DC1CBank(_ExciterBankBase):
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
    """

    KIND = "DC1C"
    STATE_ORDER = ("V_C", "V_LL", "V_R", "E_FD", "X_F")
    LIMITED_STATES = ("V_R", "E_FD")

    def __init__(self, params_list: Sequence[Mapping[str, float]],
                 saturation: str = "quadratic", ke_rule: str = "zero_vr",
                 limit_mode: str = "dynamic"):
        if ke_rule not in ("zero_vr", "psse"):
            raise ValueError(f"ke_rule must be 'zero_vr' or 'psse', not {ke_rule!r}")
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
        self._ke_computed = p["K_E"] == 0.0
        self._zeros = np.zeros(self.n_units)
        self.vref = np.zeros(self.n_units)
        self._set_limit_mode(limit_mode)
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
    def initialize(self, efd0: np.ndarray, vt0: np.ndarray) -> np.ndarray:
        """Steady state for E_FD0, V_T0 (u = 0); sets ``vref`` and the computed K_E."""
        efd0, vt0 = self._check_init_inputs(efd0, vt0, self.n_units)
        p = self.params
        se0 = self.sat.se(efd0)
        with np.errstate(divide="ignore"):
            psse = p["V_RMAX"] / (10.0 * efd0) - se0
        ke_new = -se0 if self.ke_rule == "zero_vr" else psse
        if self.ke_rule == "psse" and np.any(self._ke_computed & (efd0 <= 0.0)):
            raise ExciterInitError("DC1C: the 'psse' K_E rule needs E_FD0 > 0")
        self.ke = np.where(self._ke_computed, ke_new, p["K_E"])
        vr0 = efd0 * (self.ke + se0)
        bad = np.flatnonzero((vr0 > p["V_RMAX"]) | (vr0 < p["V_RMIN"]))
        if bad.size:
            i = int(bad[0])
            raise ExciterInitError(
                f"DC1C unit {i}: E_FD0 = {efd0[i]:.4g} needs V_R0 = {vr0[i]:.4g} outside "
                f"[V_RMIN, V_RMAX] = [{p['V_RMIN'][i]:.4g}, {p['V_RMAX'][i]:.4g}] "
                f"(units out of range: {bad.tolist()})")
        low = np.flatnonzero(efd0 < p["E_FDMIN"])
        if low.size:
            i = int(low[0])
            raise ExciterInitError(f"DC1C unit {i}: E_FD0 = {efd0[i]:.4g} < E_FDMIN = "
                                   f"{p['E_FDMIN'][i]:.4g} (units {low.tolist()})")
        y0 = vr0 / p["K_A"]
        self.vref = vt0 + y0  # V_F0 = 0, e0 = y0
        self._set_limit_mode(self.limit_mode)  # nothing frozen at a steady state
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

    def _raw_vr_efd(self, x, y, efd, dynamic: bool = False):
        p = self.params
        vr = x[self._i["V_R"]]
        f_vr = (p["K_A"] * y - vr) / p["T_A"]
        satp, dsat = self.sat.product(efd)
        f_efd = (vr - self.ke * efd - satp) / p["T_E"]
        if self.limit_mode == "latched" and not dynamic:
            return f_vr, f_efd, self._latched["V_R"], self._latched["E_FD"], dsat
        act_vr = _nonwindup_active(vr, f_vr, p["V_RMIN"], p["V_RMAX"])
        if self._has_efdmin:
            act_efd = _nonwindup_active(efd, f_efd, p["E_FDMIN"], np.inf)
        else:
            act_efd = self._ones
        return f_vr, f_efd, act_vr, act_efd, dsat

    def latch_limits(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                     ifd: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Evaluate the non-windup freeze test at an accepted (clamped) state and hold it.

        In ``limit_mode="latched"`` derivatives/jacobian use these flags until the next call;
        returns the frozen units per limited state (boolean masks).
        """
        _, y, _, efd, _ = self._signals(x, vt, u)
        _, _, act_vr, act_efd, _ = self._raw_vr_efd(x, y, efd, dynamic=True)
        self._latched = {"V_R": act_vr.copy(), "E_FD": np.array(act_efd, copy=True)}
        return {k: v == 0.0 for k, v in self._latched.items()}

    def derivatives(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                    ifd: np.ndarray | None = None) -> np.ndarray:
        """dx/dt (ifd unused by DC1C)."""
        e, y, ll, efd, vf = self._signals(x, vt, u)
        f_vr, f_efd, act_vr, act_efd, _ = self._raw_vr_efd(x, y, efd)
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
        _, _, act_vr, act_efd, dsat = self._raw_vr_efd(x, y, efd)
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

    def clamp(self, x: np.ndarray, ifd: np.ndarray | None = None) -> np.ndarray:
        """Copy of x with V_R in [V_RMIN, V_RMAX] and E_FD >= E_FDMIN (non-windup limits)."""
        p = self.params
        x = x.copy()
        iv, ie = self._i["V_R"], self._i["E_FD"]
        x[iv] = np.clip(x[iv], p["V_RMIN"], p["V_RMAX"])
        x[ie] = np.maximum(x[ie], p["E_FDMIN"])
        return x


# ----------------------------------------------------------------------------- AC4C
class AC4CBank(_ExciterBankBase):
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
    LIMITED_STATES = ("E_FD",)

    def __init__(self, params_list: Sequence[Mapping[str, float]], kc_on_lower: bool = False,
                 limit_mode: str = "dynamic"):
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
        self._set_limit_mode(limit_mode)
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
        self._set_limit_mode(self.limit_mode)  # nothing frozen at a steady state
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

    def _raw_efd(self, y, efd, ifd, dynamic: bool = False):
        p = self.params
        f = (p["K_A"] * y - efd) / p["T_A"]
        if self.limit_mode == "latched" and not dynamic:
            return f, self._latched["E_FD"]
        lo, hi = self.efd_limits(ifd)
        return f, _nonwindup_active(efd, f, lo, hi)

    def latch_limits(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                     ifd: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Evaluate the non-windup freeze test at an accepted (clamped) state and hold it.

        In ``limit_mode="latched"`` derivatives/jacobian use these flags until the next call;
        returns the frozen units (boolean mask).
        """
        _, _, y, _, efd = self._signals(x, vt, u)
        _, act = self._raw_efd(y, efd, ifd, dynamic=True)
        self._latched = {"E_FD": act.copy()}
        return {"E_FD": act == 0.0}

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

    def clamp(self, x: np.ndarray, ifd: np.ndarray | None = None) -> np.ndarray:
        """Copy of x with E_FD inside its non-windup limits (pass ifd when K_C != 0)."""
        x = x.copy()
        lo, hi = self.efd_limits(ifd)
        ie = self._i["E_FD"]
        x[ie] = np.minimum(np.maximum(x[ie], lo), hi)
        return x


ExciterBank = DC1CBank | AC4CBank


def make_exciter_bank(kind: str, params_list: Sequence[Mapping[str, float]],
                      **options) -> ExciterBank:
    """Bank for ``kind`` in {"DC1C", "AC4C"} (case-insensitive); options go to the class."""
    banks = {"DC1C": DC1CBank, "AC4C": AC4CBank}
    try:
        cls = banks[kind.upper()]
    except KeyError:
        raise ValueError(f"unknown exciter kind {kind!r}; known: {sorted(banks)}") from None
    return cls(params_list, **options)


# ----------------------------------------------------------------------------- mixed types
class CompositeExciterBank:
    """All units of several exciter types behind the bank interface, in the caller's unit order.

    ``kinds[j]`` and ``params_list[j]`` describe unit j (machine order). Internally one bank per
    kind; the state vector is the concatenation of the banks' state vectors in the order of
    ``self.kinds_present`` (within a bank unit-major as documented there), so a unit's states
    are contiguous but the units are not in machine order: use ``unit_states(j)`` or
    ``state_index(j, name)``. Inputs/outputs indexed by unit (vt, u, ifd, efd, vref) are in
    machine order.
    """

    def __init__(self, kinds: Sequence[str], params_list: Sequence[Mapping[str, float]],
                 options: Mapping[str, Mapping] | None = None, limit_mode: str = "dynamic"):
        if len(kinds) != len(params_list):
            raise ValueError("kinds and params_list differ in length")
        options = {k.upper(): v for k, v in (options or {}).items()}
        upper = [k.upper() for k in kinds]
        self.n_units = len(kinds)
        self.kinds_present = sorted(set(upper))
        self.banks: dict[str, ExciterBank] = {}
        self.unit_map: dict[str, np.ndarray] = {}  # bank-local unit -> global unit
        self._slices: dict[str, slice] = {}
        start = 0
        for kind in self.kinds_present:
            units = np.array([j for j, k in enumerate(upper) if k == kind], dtype=int)
            opts = {"limit_mode": limit_mode, **dict(options.get(kind, {}))}
            bank = make_exciter_bank(kind, [params_list[j] for j in units], **opts)
            self.banks[kind], self.unit_map[kind] = bank, units
            self._slices[kind] = slice(start, start + bank.n_states)
            start += bank.n_states
        self.n_states = start
        self._local = np.empty(self.n_units, dtype=int)  # global unit -> bank-local index
        self._kind_of = list(upper)
        for units in self.unit_map.values():
            self._local[units] = np.arange(len(units))
        self.state_names = [self.banks[k].state_names[self._local[j]]
                            for j, k in enumerate(upper)]
        self._build_patterns()
        efd_idx = np.array([self.state_index(j, "E_FD") for j in range(self.n_units)])
        self.defd_dx = sp.csr_matrix(
            (np.ones(self.n_units), (np.arange(self.n_units), efd_idx)),
            shape=(self.n_units, self.n_states))
        self._efd_idx = efd_idx

    def _build_patterns(self) -> None:
        def stack(which: int, col_map) -> tuple[np.ndarray, np.ndarray]:
            indices, indptr, nnz = [], [np.zeros(1, dtype=np.int64)], 0
            for kind in self.kinds_present:
                ind, ptr = self.banks[kind].jacobian_patterns()[which]
                indices.append(col_map(kind, ind))
                indptr.append(ptr[1:].astype(np.int64) + nnz)
                nnz += len(ind)
            cat = np.concatenate
            return (cat(indices).astype(np.int32) if indices else np.zeros(0, np.int32),
                    cat(indptr).astype(np.int32))

        self._pat = (stack(0, lambda k, ind: ind + self._slices[k].start),
                     stack(1, lambda k, ind: self.unit_map[k][ind]),
                     stack(2, lambda k, ind: self.unit_map[k][ind]))
        shapes = ((self.n_states, self.n_states), (self.n_states, self.n_units),
                  (self.n_states, self.n_units))
        self._templates = tuple(sp.csr_matrix((np.zeros(len(ind)), ind, ptr), shape=shape)
                                for (ind, ptr), shape in zip(self._pat, shapes, strict=True))

    @property
    def vref(self) -> np.ndarray:
        """V_REF per unit (machine order); a copy: assign the whole array to change it."""
        out = np.zeros(self.n_units)
        for kind, bank in self.banks.items():
            out[self.unit_map[kind]] = bank.vref
        return out

    @vref.setter
    def vref(self, value: np.ndarray) -> None:
        value = np.broadcast_to(np.asarray(value, dtype=float), (self.n_units,))
        for kind, bank in self.banks.items():
            bank.vref = value[self.unit_map[kind]].copy()

    def unit_states(self, unit: int) -> np.ndarray:
        """Global indices of unit ``unit``'s states (in its bank's STATE_ORDER)."""
        kind = self._kind_of[unit]
        bank, loc = self.banks[kind], self._local[unit]
        return self._slices[kind].start + np.arange(bank.state_offsets[loc],
                                                    bank.state_offsets[loc + 1])

    def state_index(self, unit: int, name: str) -> int:
        kind = self._kind_of[unit]
        return self._slices[kind].start + self.banks[kind].state_index(self._local[unit], name)

    def _split(self, kind: str, arr: np.ndarray | None) -> np.ndarray | None:
        return None if arr is None else np.asarray(arr, dtype=float)[self.unit_map[kind]]

    def initialize(self, efd0: np.ndarray, vt0: np.ndarray,
                   ifd0: np.ndarray | None = None) -> np.ndarray:
        efd0 = np.broadcast_to(np.asarray(efd0, dtype=float), (self.n_units,))
        vt0 = np.broadcast_to(np.asarray(vt0, dtype=float), (self.n_units,))
        x0 = np.empty(self.n_states)
        for kind, bank in self.banks.items():
            args = (self._split(kind, efd0), self._split(kind, vt0))
            try:
                if isinstance(bank, AC4CBank):
                    x0[self._slices[kind]] = bank.initialize(*args, self._split(kind, ifd0))
                else:
                    x0[self._slices[kind]] = bank.initialize(*args)
            except ExciterInitError as err:
                raise ExciterInitError(f"{err} [bank-local unit index; global units of "
                                       f"{kind}: {self.unit_map[kind].tolist()}]") from err
        return x0

    def derivatives(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                    ifd: np.ndarray | None = None) -> np.ndarray:
        dx = np.empty(self.n_states)
        for kind, bank in self.banks.items():
            sl, um = self._slices[kind], self.unit_map[kind]
            dx[sl] = bank.derivatives(x[sl], vt[um], u[um], self._split(kind, ifd))
        return dx

    def jacobian_patterns(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        return self._pat

    def jacobian_data(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                      ifd: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        parts = [self.banks[k].jacobian_data(x[self._slices[k]], vt[self.unit_map[k]],
                                             u[self.unit_map[k]], self._split(k, ifd))
                 for k in self.kinds_present]
        return tuple(np.concatenate([p[w] for p in parts]) for w in range(3))

    def jacobian(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                 ifd: np.ndarray | None = None
                 ) -> tuple[sp.csr_matrix, sp.csr_matrix, sp.csr_matrix]:
        data = self.jacobian_data(x, vt, u, ifd)
        return tuple(_csr_like(t, d) for t, d in zip(self._templates, data, strict=True))

    def efd(self, x: np.ndarray) -> np.ndarray:
        return x[self._efd_idx]

    def clamp(self, x: np.ndarray, ifd: np.ndarray | None = None) -> np.ndarray:
        out = x.copy()
        for kind, bank in self.banks.items():
            sl = self._slices[kind]
            out[sl] = bank.clamp(x[sl], self._split(kind, ifd))
        return out

    def latch_limits(self, x: np.ndarray, vt: np.ndarray, u: np.ndarray,
                     ifd: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Each bank's ``latch_limits``; returns frozen masks per limited state, machine order."""
        frozen: dict[str, np.ndarray] = {}
        for kind, bank in self.banks.items():
            sl, um = self._slices[kind], self.unit_map[kind]
            for name, mask in bank.latch_limits(x[sl], vt[um], u[um],
                                                self._split(kind, ifd)).items():
                frozen.setdefault(name, np.zeros(self.n_units, dtype=bool))[um] = mask
        return frozen
