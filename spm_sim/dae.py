"""Simultaneous implicit trapezoidal integration of a semi-explicit DAE
    dx/dt = f(x, y),   0 = g(x, y)
with a sparse (chord/"dishonest") Newton iteration: the LU factorization of the iteration
matrix is kept across iterations and steps while Newton contracts fast enough, and is redone
from the current point when convergence slows, when h changes or after an event
(B. Stott, "Power system dynamic response calculations", Proc. IEEE 67(2), 1979; the same
scheme as PSS/E-style and ANDES' implicit trapezoid). Memory: the solver keeps only the
current point and one factorization.

A model provides nx, ny, residual(x, y) -> (f, g) and jacobian(x, y) -> A (scipy.sparse, of
d[f; g]/d[x; y], (nx+ny)^2; fastest as CSC with stored diagonal entries and a pattern whose
index arrays are reused between calls), and optionally begin_step(x_n, y_n) (called at each
step's start) and project(x, y) -> (x, side) for states with non-windup limits (side: -1 at
the lower limit, +1 at the upper, 0 free). That makes the step a projected trapezoid,
x_{n+1} = clamp(x_n + h/2 (f_n + f_{n+1})): each iterate is projected into the limits, and a
state at a limit is held there (equation x_i = limit, identity row in the iteration matrix)
while the limiter freezes it (its derivative there is exactly 0: at the limit and pushing
outward, the exciter banks' "dynamic" rule) or while the unconstrained trapezoid target
x_n + h/2 (f_n + f_{n+1}) lies beyond the limit. A model may mark states (optional
attribute limit_by_target, a bool per state) whose derivative it never freezes: those are
held only while that target, with their unfrozen derivative at the limit, lies beyond the
limit, and their derivative is 0 while held (ANDES's AntiWindup: at the limit and pushing
outward, the derivative reset to 0; a state reaching its limit within a step ends inside
when a trapezoid solution exists there). Without this a limited state can have no
step solution at all (the derivative jumps at the limit, or the trajectory crosses the limit
and turns back within the step).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.sparse as sp

from spm_sim.sparse_lu import DEFAULT_BACKEND, SingularMatrixError, SparseLU

log = logging.getLogger(__name__)


class NewtonError(RuntimeError):
    """Newton did not converge (reason in the message)."""


class DAEModel(Protocol):
    nx: int
    ny: int

    def residual(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def jacobian(self, x: np.ndarray, y: np.ndarray) -> sp.coo_matrix: ...


@dataclass
class SolverStats:
    steps: int = 0
    iterations: int = 0
    factorizations: int = 0
    algebraic_solves: int = 0


class TrapezoidalSolver:
    """Fixed-step implicit trapezoid with a reused sparse LU (see module docstring)."""

    def __init__(self, model: DAEModel, tol: float = 1e-9, max_iter: int = 25,
                 slow_ratio: float = 0.05, linear: str = DEFAULT_BACKEND):
        self.model = model
        # one factorization object for the run: KLU keeps its ordering across refactors
        self._linear = SparseLU(linear)
        self.linear = self._linear.backend
        self.tol = tol
        self.max_iter = max_iter
        self.slow_ratio = slow_ratio
        self.stats = SolverStats()
        self._lu: SparseLU | None = None  # the factor in use, None: refactor first
        self._lu_h: float | None = None
        self._lu_hold: np.ndarray | None = None
        self._diag_for: np.ndarray | None = None
        self._diag_pos: np.ndarray | None = None
        # the last two accepted points (same h), for the extrapolation predictor
        self._hist: list[tuple[np.ndarray, np.ndarray]] = []
        self._hist_h: float | None = None

    def invalidate(self) -> None:
        """Forget the factorization and the predictor history (the model's equations
        changed, e.g. an event: the trajectory has a corner there)."""
        self._lu = None
        self._hist = []

    def _predict(self, x_n: np.ndarray, y_n: np.ndarray, h: float
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Initial Newton guess: quadratic (or linear) extrapolation through the last
        accepted points of the same step size, else the current point."""
        hist = self._hist
        if not hist or self._hist_h is None or abs(self._hist_h - h) > 1e-12 * h:
            self._hist = []
            return x_n.copy(), y_n.copy()
        if len(hist) == 1:
            return 2.0 * x_n - hist[0][0], 2.0 * y_n - hist[0][1]
        (x2, y2), (x1, y1) = hist
        return 3.0 * (x_n - x1) + x2, 3.0 * (y_n - y1) + y2

    def _remember(self, x_n: np.ndarray, y_n: np.ndarray, h: float) -> None:
        if self._hist_h is None or abs(self._hist_h - h) > 1e-12 * h:
            self._hist = []
        self._hist_h = h
        self._hist.append((x_n.copy(), y_n.copy()))
        if len(self._hist) > 2:
            self._hist.pop(0)

    def _iteration_matrix(self, a: sp.spmatrix, h: float, hold: np.ndarray | None = None
                          ) -> sp.csc_matrix:
        """[[I - h/2 f_x, -h/2 f_y], [g_x, g_y]] from A = d[f; g]/d[x; y]; rows of held
        states replaced by identity rows."""
        nx = self.model.nx
        n = nx + self.model.ny
        a = a if sp.isspmatrix_csc(a) else sp.csc_matrix(a)
        if self._diag_for is not a.indices:  # new pattern: where are the x-row diagonals?
            col_of = np.repeat(np.arange(n), np.diff(a.indptr))
            pos = np.flatnonzero((a.indices == col_of) & (col_of < nx))
            self._diag_pos = pos if len(pos) == nx else None
            self._diag_for = a.indices
        w = np.where(a.indices < nx, -0.5 * h, 1.0)
        data = w * a.data
        self._lu_hold = None if hold is None else hold.copy()
        if self._diag_pos is None:  # pattern without stored diagonals: held rows kept as is
            return sp.csc_matrix((data, a.indices, a.indptr), shape=(n, n)) + sp.diags(
                np.r_[np.ones(nx), np.zeros(n - nx)], format="csc")
        data[self._diag_pos] += 1.0
        if hold is not None and hold.any():
            rows = np.zeros(n, dtype=bool)
            rows[:nx] = hold
            data[rows[a.indices]] = 0.0
            data[self._diag_pos[hold]] = 1.0
        return sp.csc_matrix((data, a.indices, a.indptr), shape=(n, n))

    def _factor(self, x: np.ndarray, y: np.ndarray, h: float,
                hold: np.ndarray | None = None) -> None:
        jac = self._iteration_matrix(self.model.jacobian(x, y), h, hold)
        try:
            self._linear.factor(jac)
        except SingularMatrixError as exc:
            raise NewtonError(f"singular iteration matrix ({exc})") from exc
        self._lu = self._linear
        self._lu_h = h
        self.stats.factorizations += 1

    def step(self, x_n: np.ndarray, y_n: np.ndarray, f_n: np.ndarray, h: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One trapezoidal step of size h from (x_n, y_n) with f_n = f(x_n, y_n)."""
        model = self.model
        nx = model.nx
        x, y = self._predict(x_n, y_n, h)
        base = x_n + 0.5 * h * f_n
        if self._lu is not None and self._lu_h != h:
            self._lu = None
        since_factor = 1
        prev = np.inf
        project = getattr(model, "project", None)
        begin = getattr(model, "begin_step", None)
        by_target = getattr(model, "limit_by_target", None)
        if begin is not None:
            begin(x_n, y_n)
        for _ in range(self.max_iter):
            hold = side = None
            if project is not None:
                x, side = project(x, y)
            f, g = model.residual(x, y)
            res = np.concatenate([x - 0.5 * h * f - base, g])
            if side is not None:
                # held: at a limit and frozen there (f = 0), or the target beyond the limit;
                # limit_by_target states (f never frozen): the target beyond it alone, and
                # their derivative is 0 while held
                frozen = f == 0.0 if by_target is None else (f == 0.0) & ~by_target
                hold = (side != 0) & (frozen | (side * res[:nx] < 0.0))
                res[:nx][hold] = 0.0
                if by_target is not None:
                    f[hold & by_target] = 0.0
                if self._lu is not None and not _same_mask(hold, self._lu_hold):
                    since_factor = 1
                    prev = 0.0  # force a refactor with the new held rows
            nrm = float(np.max(np.abs(res)))
            if not np.isfinite(nrm):
                raise NewtonError("non-finite residual")
            if nrm < self.tol:
                self.stats.steps += 1
                self._remember(x_n, y_n, h)
                return x, y, f
            if self._lu is None or (nrm > self.slow_ratio * prev and since_factor >= 1):
                self._factor(x, y, h, hold)  # slow contraction: Jacobian at this point
                since_factor = 0
            dz = self._lu.solve(-res)
            x += dz[:nx]
            y += dz[nx:]
            prev = nrm
            since_factor += 1
            self.stats.iterations += 1
        raise NewtonError(f"trapezoid Newton did not converge in {self.max_iter} iterations "
                          f"(residual {nrm:.3e})")

    def solve_algebraic(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Solve g(x, y) = 0 for y with x frozen (after a discontinuity)."""
        model = self.model
        nx = model.nx
        y = y.copy()
        self.stats.algebraic_solves += 1
        lu = None
        network = SparseLU(self._linear.backend)
        prev = np.inf
        for _ in range(self.max_iter):
            _, g = model.residual(x, y)
            nrm = float(np.max(np.abs(g)))
            if not np.isfinite(nrm):
                raise NewtonError("non-finite algebraic residual")
            if nrm < self.tol:
                return y
            if lu is None or nrm > self.slow_ratio * prev:
                try:
                    network.factor(sp.csc_matrix(model.jacobian(x, y))[nx:, nx:])
                except SingularMatrixError as exc:
                    raise NewtonError(f"singular network matrix ({exc})") from exc
                lu = network
            y += lu.solve(-g)
            prev = nrm
        raise NewtonError(f"algebraic re-solve did not converge (residual {nrm:.3e})")


def _same_mask(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    a_any = a is not None and bool(a.any())
    b_any = b is not None and bool(b.any())
    if not a_any and not b_any:
        return True
    return a_any and b_any and np.array_equal(a, b)
