"""What the IEEE 421.5 exciter banks share: saturation, the unit-major state layout, the
constant Jacobian patterns, parameter checks and the bank base class (transducer, lead-lag,
limits, Jacobian assembly)."""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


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
class ExciterBankBase:
    """Shared plumbing: layout, transducer, lead-lag, Jacobian assembly, clamp.

    Stabilizer hook: the input u of ``derivatives`` and ``jacobian`` is everything summed at
    the unit's summing junction, the controller's u plus its stabilizer's V_SS
    (spm_sim.stabilizers; ANDES sums a PSS's vsout into the exciter's vi the same way). The
    plant (spm_sim.spm_model ``exciter_inputs``) forms the sum and chains the bank's df/du
    (the third matrix of ``jacobian``) with dV_SS/d[x; y]; a bank needs no code of its own
    to take a stabilizer, only u at its summing junction and an exact df/du.
    """

    KIND = ""
    STATE_ORDER: tuple[str, ...] = ()
    # E_FD out = (1 + ω/ω_s) times the bank's E_FD (ANDES EXDC2's vout = ω v_p); the plant
    # (spm_sim.spm_model) applies it, the bank's equations see its own E_FD
    speed_output = False
    # False: the non-windup limits' derivative is never set to 0 by the bank; the solver
    # holds a state at its limit by the trapezoid target instead (spm_sim.dae
    # limit_by_target; ANDES's AntiWindup)
    freeze_at_limits = True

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

    def state_index(self, unit: int, name: str) -> int:
        """Global index of state ``name`` of unit ``unit`` (KeyError if the unit lacks it)."""
        idx = int(self._layout.full_index[name][unit])
        if idx < 0:
            raise KeyError(f"{self.KIND} unit {unit} has no state {name}")
        return idx

    def efd(self, x: np.ndarray) -> np.ndarray:
        """E_FD per unit."""
        return x[self._i["E_FD"]]

    def box_limits(self, ifd: np.ndarray | None = None, vt: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Per state, its non-windup (lower, upper) limit, ±inf where the state is free; a
        K_C I_FD-dependent limit at the given field current (None = zeros), a V_T-scaled
        one at the given V_T (None: unscaled)."""
        lo = np.full(self.n_states, -np.inf)
        hi = np.full(self.n_states, np.inf)
        for name, (low, high) in self._state_limits(ifd, vt).items():
            lo[self._i[name]], hi[self._i[name]] = low, high
        return lo, hi

    def _state_limits(self, ifd: np.ndarray | None, vt: np.ndarray | None = None
                      ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Limited state name -> per-unit (lower, upper) limits."""
        raise NotImplementedError

    def clamp(self, x: np.ndarray, ifd: np.ndarray | None = None,
              vt: np.ndarray | None = None) -> np.ndarray:
        """Copy of x inside the non-windup limits (pass ifd, vt when a limit depends on
        them)."""
        lo, hi = self.box_limits(ifd, vt)
        return np.minimum(np.maximum(x, lo), hi)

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
