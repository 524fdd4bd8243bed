"""The sparse LU backends (spm_sim.sparse_lu): each against numpy's dense solve, and the two
against each other on a whole run (SuperLU and KLU are independent implementations).

kvxopt (the KLU backend) is installed by ./spm setup: a missing kvxopt fails here, it is not
skipped."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import yaml

from spm_sim.scenario import ScenarioError, load_scenario, scenario_dir, validate_scenario
from spm_sim.simulator import Simulator, run
from spm_sim.sparse_lu import SingularMatrixError, SparseLU, resolve_backend

BACKENDS = ("superlu", "klu")


def _matrix(seed: int, n: int = 80) -> sp.csc_matrix:
    rng = np.random.default_rng(seed)
    a = sp.random(n, n, density=0.06, random_state=rng, format="csc")
    return (a + sp.diags(4.0 + rng.random(n))).tocsc()


def test_klu_is_the_default_where_kvxopt_is_installed():
    import kvxopt  # noqa: F401  (requirements/runtime.txt)
    assert resolve_backend("auto") == "klu"
    assert Simulator(load_scenario("s2_fault_bus1")).solver.linear == "klu"


@pytest.mark.parametrize("backend", BACKENDS)
def test_solve_equals_dense_solve_and_refactor_reuses_the_pattern(backend):
    lu = SparseLU(backend)
    a = _matrix(1)
    b = np.arange(a.shape[0], dtype=float)
    lu.factor(a)
    np.testing.assert_allclose(lu.solve(b), np.linalg.solve(a.toarray(), b), rtol=0,
                               atol=1e-12)
    # same pattern, new values (KLU keeps its ordering and only refactors numerically)
    a2 = a.copy()
    a2.data = a2.data * np.linspace(0.5, 2.0, a2.nnz)
    lu.factor(a2)
    np.testing.assert_allclose(lu.solve(b), np.linalg.solve(a2.toarray(), b), rtol=0,
                               atol=1e-12)
    # a new pattern
    a3 = _matrix(2)
    lu.factor(a3)
    np.testing.assert_allclose(lu.solve(b), np.linalg.solve(a3.toarray(), b), rtol=0,
                               atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_singular_matrix_is_reported(backend):
    a = sp.csc_matrix(np.array([[1.0, 2.0], [2.0, 4.0]]))
    with pytest.raises(SingularMatrixError):
        SparseLU(backend).factor(a)


def test_unknown_backend_is_refused_in_the_scenario():
    with pytest.raises(ValueError, match="unknown sparse LU backend"):
        resolve_backend("umfpack")
    path = scenario_dir() / "s2_fault_bus1.yaml"
    raw = yaml.safe_load(path.read_text())
    raw["solver"] = {**(raw.get("solver") or {}), "linear": "umfpack"}
    with pytest.raises(ScenarioError, match=r"solver\.linear"):
        validate_scenario(raw, path)


def test_superlu_and_klu_give_the_same_run():
    """Self-consistency across two independent LU libraries: a fault, its clearing and the
    swing after it, 2 s of S2 with the IEEE exciters."""
    base = load_scenario("s2_fault_bus1").with_(t_end=2.0)
    trajs = {}
    for backend in BACKENDS:
        sc = base.with_(solver={**base.solver, "linear": backend})
        assert Simulator(sc).solver.linear == backend
        trajs[backend] = run(sc, None, "none")
    a, b = trajs["superlu"], trajs["klu"]
    assert not a.diverged and not b.diverged
    for name in ("omega", "delta", "e_fd", "bus_v"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-10,
                                   err_msg=name)
