#!/usr/bin/env python3
"""Benchmark of the small-signal analysis: time to linearize and solve, and where dense eig
stops being the right tool.

    nice -n 10 .venv/bin/python scripts/bench_small_signal.py [--repeat 3] [--andes]
        [--copies 1 2 4 8] [--sparse-copies 1 4 16 32] [--max-dense-states 3000]

Part 1, the 118-bus case (median of --repeat runs, wall seconds): plant linearization
(SPMModel Jacobian, sparse LU of g_y, A = f_x - f_y g_y^-1 g_x), controller linearization,
closed-loop matrices (incl. the expm of the zero-order hold), dense eig with left and right
vectors of the continuous and of the sampled loop. With --andes, ANDES 2.0's own EIG
(calc_As + eig + participation, as it reports it) on the same cases, in the same run: the
peer.
Part 2, scaling: k disconnected copies of the 118-bus two-axis DAE with exciters (in each
copy but the first, every machine's inertia and time constants scaled by a random factor in
[0.8, 1.25], so the copies' spectra differ as a larger grid's would), n = 359 k states.
Dense: every eigenvalue with both eigenvectors (scipy.linalg.eig). Sparse: ARPACK shift-
invert on the block DAE Jacobian, A never formed, the SPARSE_MODES_PER_SHIFT modes nearest
each of the SPARSE_SHIFTS (spm_sim.small_signal), with left vectors. Dense is O(n^3) in time
and O(n^2) in memory; the sparse path costs about linearly in n per mode found, but finds
only the modes near its shifts.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from aec_node import small_signal as closed  # noqa: E402
from spm_sim import small_signal as ss  # noqa: E402
from spm_sim.paths import config_dir  # noqa: E402
from spm_sim.scenario import load_scenario  # noqa: E402
from spm_sim.simulator import Simulator  # noqa: E402

CASES = (("classical", "none", "none"), ("two_axis", "none", "none"),
         ("two_axis", "avr_summing", "none"), ("two_axis", "avr_summing", "aec"),
         ("two_axis", "avr_summing", "rnc"))


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def bench_case(machine_model: str, exciter_input: str, kind: str) -> dict[str, float]:
    sc = load_scenario("s2_fault_bus1").with_(machine_model=machine_model,
                                              exciter_input=exciter_input, events=[],
                                              controllers={"default": kind})
    sim = Simulator(sc)
    plant, t_plant = timed(lambda: ss.linearize(sim))
    ctrls = closed.build_controllers(sim, config_dir() / "controllers.yaml")
    loop, t_ctrl = timed(lambda: closed.closed_loop(sim, plant, ctrls))
    a_cl, t_acl = timed(loop.continuous)
    m_cl, t_mcl = timed(loop.sampled)
    states = loop.states
    _, t_eig = timed(lambda: ss.modal_analysis(a_cl, states, plant.n_machines))
    _, t_eig_s = timed(lambda: ss.modal_analysis(m_cl, states, plant.n_machines, dt=0.01))
    return {"n": len(states), "linearize plant": t_plant, "linearize controllers": t_ctrl,
            "closed-loop matrices": t_acl + t_mcl, "eig continuous": t_eig,
            "eig sampled": t_eig_s, "total": t_plant + t_ctrl + t_acl + t_mcl + t_eig + t_eig_s}


def bench_andes(repeat: int) -> dict[str, float]:
    import tempfile

    import andes_eig_oracle
    import andes_env

    out: dict[str, float] = {}
    andes_env.prepare_oracle()
    for case, (mm, ei) in (("classical", ("classical", "none")),
                           ("two-axis-exciters", ("two_axis", "avr_summing"))):
        sim = Simulator(load_scenario("s2_fault_bus1").with_(machine_model=mm,
                                                             exciter_input=ei, events=[]))
        spec = andes_eig_oracle.eig_spec(sim, case)
        times, walls = [], []
        for _ in range(repeat):
            with tempfile.TemporaryDirectory() as tmp:
                res = andes_eig_oracle.run_eig_oracle(spec, Path(tmp))
            times.append(float(res["timing_eig"]))
            walls.append(float(res["process_wall"]))
        out[case] = (statistics.median(times), statistics.median(walls), len(res["mu"]))
    return out


def copies_jacobian(plant: ss.PlantLinearization, k: int) -> tuple[sp.csc_matrix, int,
                                                                   np.ndarray]:
    """Block-diagonal DAE Jacobian of k copies, reordered [x of all copies; y of all
    copies], and the kept-state indices. In copy i > 0 every machine's inertia and every
    time constant of its own states (E'_d, E'_q, its exciter's) is scaled by a random factor
    in [0.8, 1.25] (those rows of f divided by it; seeded), so the copies' spectra differ as
    a larger grid's would instead of repeating k times."""
    jac = plant.jacobian.tocsr()
    nx = plant.nx_full
    n = jac.shape[0]
    scaled = np.array([kd != "delta" for kd in plant.states.kind])
    rows, machine = plant.keep[scaled], plant.states.machine[scaled]
    rng = np.random.default_rng(15)
    blocks = []
    for i in range(k):
        scale = np.ones(n)
        if i:
            factor = rng.uniform(0.8, 1.25, plant.n_machines)
            scale[rows] = 1.0 / factor[machine]
        blocks.append(sp.diags(scale) @ jac)
    big = sp.block_diag(blocks, format="csr")
    order = np.concatenate([np.arange(nx) + i * n for i in range(k)]
                           + [np.arange(nx, n) + i * n for i in range(k)])
    big = big[order][:, order].tocsc()
    keep = np.concatenate([plant.keep + i * nx for i in range(k)])
    return big, k * nx, keep


def dense_state_matrix(jac: sp.csc_matrix, nx: int, keep: np.ndarray) -> np.ndarray:
    fx, fy, gx, gy = jac[:nx, :nx], jac[:nx, nx:], jac[nx:, :nx], jac[nx:, nx:]
    yx = -spla.splu(gy.tocsc()).solve(np.asarray(gx[:, keep].todense()))
    return fx[keep][:, keep].toarray() + np.asarray(fy[keep] @ yx)


def bench_scaling(plant: ss.PlantLinearization, copies: list[int], sparse_copies: list[int],
                  max_dense: int) -> list[tuple]:
    rows = []
    for k in sorted(set(copies) | set(sparse_copies)):
        jac, nx, keep = copies_jacobian(plant, k)
        n = len(keep)
        t_dense = mem = None
        if k in copies and n <= max_dense:
            a, t_form = timed(lambda jac=jac, nx=nx, keep=keep: dense_state_matrix(jac, nx, keep))
            _, t_eig = timed(lambda a=a: sla.eig(a, left=True, right=True))
            t_dense = t_form + t_eig
            mem = 4 * n * n * 16 / 2**20  # A, V, W (complex) and workspace, MiB
        t_sparse = n_found = None
        if k in sparse_copies:
            system = ss.ShiftInvertSystem(jac, nx, keep)
            (lam, _, _), t_sparse = timed(system.eigs)
            n_found = len(lam)
        rows.append((k, n, t_dense, mem, t_sparse, n_found))
        dense_txt = f"{t_dense:8.2f} s ({mem:6.0f} MiB)" if t_dense is not None else "       -"
        sparse_txt = (f"{t_sparse:8.2f} s, {n_found} modes" if t_sparse is not None else "-")
        print(f"  {k:3d} copies {n:6d} states | dense {dense_txt} | shift-invert {sparse_txt}",
              flush=True)
    return rows


def main() -> int:
    logging.basicConfig(level=logging.WARNING)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--andes", action="store_true", help="ANDES's EIG as the peer")
    p.add_argument("--copies", type=int, nargs="*", action="extend", default=None)
    p.add_argument("--sparse-copies", type=int, nargs="*", action="extend", default=None)
    p.add_argument("--max-dense-states", type=int, default=3000)
    args = p.parse_args()
    # repeated, they add up; absent, the defaults
    args.copies = [1, 2, 4, 8] if args.copies is None else args.copies
    args.sparse_copies = [1, 4, 16] if args.sparse_copies is None else args.sparse_copies
    print("Part 1: 118-bus case, median wall seconds of", args.repeat, "runs")
    keys = ("linearize plant", "linearize controllers", "closed-loop matrices",
            "eig continuous", "eig sampled", "total")
    print(f"  {'case':38s} {'n':>5s} " + " ".join(f"{k[:14]:>14s}" for k in keys))
    for case in CASES:
        runs = [bench_case(*case) for _ in range(args.repeat)]
        med = {k: statistics.median(r[k] for r in runs) for k in keys}
        label = "/".join(case)
        print(f"  {label:38s} {runs[0]['n']:5d} " + " ".join(f"{med[k]:14.3f}" for k in keys),
              flush=True)
    if args.andes:
        print("  peer, same run: ANDES 2.0 EIG (its calc_As + eig + participation; process)")
        for case, (t_eig, wall, n) in bench_andes(args.repeat).items():
            print(f"  ANDES {case:32s} {n:5d} eig {t_eig:.3f} s, whole process {wall:.2f} s")
    print("Part 2: k copies of the 118-bus two-axis DAE with exciters")
    sim = Simulator(load_scenario("s2_fault_bus1").with_(events=[]))
    bench_scaling(ss.linearize(sim), args.copies, args.sparse_copies, args.max_dense_states)
    return 0


if __name__ == "__main__":
    sys.exit(main())
