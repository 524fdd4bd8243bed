"""The one place for the sparse LU factorizations of the time-domain solver (spm_sim.dae):
which library factors the Newton iteration matrix, and how.

Two backends, the same interface (``factor(csc)`` then ``solve(b)``):

- ``klu``: SuiteSparse's KLU through the ``kvxopt`` package, the solver ANDES uses. KLU was
  made for circuit matrices like this one and keeps its ordering between refactorizations
  of the same pattern: whole offline runs of case118 take about 1.3-1.5x less CPU than with
  SuperLU (``scripts/bench_screen.py`` times both side by side).
- ``superlu``: scipy's SuperLU (BSD), always present.

The default, ``auto``, is KLU when kvxopt imports, else SuperLU; a scenario can pin either
(``solver: {linear: superlu}``). ``./spm setup`` installs kvxopt. It is GPL-3.0-or-later
while this project is Apache-2.0: the product runs without it, so an installation that must
hold no GPL code leaves it out (``.venv/bin/pip uninstall kvxopt``) and gets SuperLU.

Both give the same trajectories to round-off (a test compares them); which one ran is
logged once per simulator.
"""

from __future__ import annotations

import importlib.util
import logging

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

log = logging.getLogger(__name__)

BACKENDS = ("superlu", "klu", "auto")
DEFAULT_BACKEND = "auto"


class SingularMatrixError(RuntimeError):
    """The matrix is exactly singular (the backend's message says where)."""


def klu_available() -> bool:
    return importlib.util.find_spec("kvxopt") is not None


def resolve_backend(name: str) -> str:
    """The backend a setting names: ``auto`` is KLU when kvxopt imports, else SuperLU."""
    if name not in BACKENDS:
        raise ValueError(f"unknown sparse LU backend {name!r}; allowed {list(BACKENDS)}")
    if name == "auto":
        return "klu" if klu_available() else "superlu"
    if name == "klu" and not klu_available():
        raise ValueError("solver.linear: klu needs the kvxopt package (GPL-3.0-or-later; "
                         "./spm setup installs it): .venv/bin/pip install kvxopt, or use "
                         "superlu or auto")
    return name


def _kvxopt() -> tuple:
    """kvxopt's KLU and matrix types, imported only when a run uses KLU (the package is
    GPL-3.0+ and optional: the product runs without it)."""
    from kvxopt import klu, matrix, spmatrix

    return klu, matrix, spmatrix


class SparseLU:
    """Factor square CSC matrices one after another and solve with the latest factor.

    KLU's symbolic analysis (block triangular form and ordering) is kept while the sparsity
    pattern stays the same (the solver's iteration matrix keeps its pattern between network
    changes), so a refactorization is numeric only."""

    def __init__(self, backend: str = DEFAULT_BACKEND):
        self.backend = resolve_backend(backend)
        if self.backend == "klu":
            self._klu, self._matrix, self._spmatrix = _kvxopt()
        self._superlu = None
        self._klu_pattern: tuple[np.ndarray, np.ndarray] | None = None
        self._klu_matrix = None
        self._klu_symbolic = None
        self._klu_numeric = None

    def factor(self, a: sp.csc_matrix) -> None:
        if self.backend == "klu":
            self._factor_klu(a)
            return
        try:
            self._superlu = spla.splu(a)
        except RuntimeError as exc:  # scipy: "Factor is exactly singular"
            raise SingularMatrixError(str(exc)) from exc

    def solve(self, b: np.ndarray) -> np.ndarray:
        if self.backend == "klu":
            rhs = self._matrix(b)
            self._klu.solve(self._klu_matrix, self._klu_symbolic, self._klu_numeric, rhs)
            return np.array(rhs).reshape(-1)
        return self._superlu.solve(b)

    def _factor_klu(self, a: sp.csc_matrix) -> None:
        if not a.has_sorted_indices:
            a = a.sorted_indices()
        pat = self._klu_pattern
        if pat is None or not (pat[0] is a.indices or (
                len(pat[0]) == len(a.indices) and np.array_equal(pat[0], a.indices)
                and np.array_equal(pat[1], a.indptr))):
            self._new_klu_pattern(a)
        else:
            self._klu_matrix.V = self._matrix(a.data)
        try:
            self._klu_numeric = self._klu.numeric(self._klu_matrix, self._klu_symbolic)
        except ArithmeticError as exc:  # kvxopt: "singular matrix"
            raise SingularMatrixError(str(exc)) from exc

    def _new_klu_pattern(self, a: sp.csc_matrix) -> None:
        matrix = self._matrix
        n = a.shape[0]
        cols = np.repeat(np.arange(n, dtype=np.int64), np.diff(a.indptr))
        mat = self._spmatrix(matrix(a.data), matrix(a.indices.astype(np.int64)), matrix(cols),
                             (n, n))
        if len(mat.V) != a.nnz:  # kvxopt sums duplicates: a.data would no longer map onto V
            raise ValueError("sparse LU: the matrix has duplicate entries")
        self._klu_matrix = mat
        self._klu_symbolic = self._klu.symbolic(mat)
        self._klu_pattern = (a.indices, a.indptr)
