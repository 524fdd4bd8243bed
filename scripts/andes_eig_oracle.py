#!/usr/bin/env python3
"""ANDES's small-signal (EIG) routine on the product's own case data: a subprocess oracle.

Two roles, like ``scripts/andes_env.py``:
- inside the ANDES venv (never imported by the product):
      .venv-andes/bin/python scripts/andes_eig_oracle.py INPUT.json OUTPUT.npz
  builds the ANDES system exactly as the time-domain oracle does
  (``scripts/andes_oracle.py: build_system``, same input JSON, events ignored), solves the
  power flow, initializes and runs ``EIG`` (ANDES 2.0 ``andes.routines.eig.EIG``: the state
  matrix A_s = T^-1 (f_x - f_y g_y^-1 g_x) with states of zero time constant folded into the
  algebraic part, dense ``numpy.linalg.eig``, participation factors |W|∘|V| normalized per
  mode; https://docs.andes.app/en/latest/ , "Eigenvalue analysis").
- from the product's venv: ``eig_spec(sim, case)`` writes the input from a product Simulator,
  ``files_eig_spec(raw, dyr, case)`` one for a raw and dyr file that ANDES reads itself;
  ``run_eig_oracle(spec, workdir) -> dict`` runs the above in a subprocess of the ANDES venv
  (``andes_env.ensure_andes_env``) and reads its npz.

Output npz: mu (complex eigenvalues, ANDES order), pfactors (modes x states, as ANDES 2.0.0
returns them: its calc_pfactor divides each state's column by one mode's sum after
transposing, ``pfactor[:, item] /= W_abs[item]``, so a mode's factors do not sum to 1),
right, left (ANDES's right eigenvectors N, columns, and left ones W = inv(N)^T, columns),
x_name (ANDES state names), x_machine (each state's machine as "bus/PSS-E id", "" for none:
files specs), As (the dense state matrix), init_residual (max |f| of the initialized
differential equations, 0 at an equilibrium), timing_eig (s, ANDES's own calc_As + eig +
participation), andes_version, fd_rows_max_change (NaN unless the input's ``fd_rows``,
a list of ANDES model names, asked for EIG with those models' Jacobian rows replaced by
central differences of ANDES's own residual: ``_eig_with_fd_rows`` says why).
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger("andes_eig_oracle")

HERE = Path(__file__).resolve().parent


# ------------------------------------------------------------------ inside the ANDES venv
def run_eig(spec: dict) -> dict[str, Any]:
    sys.path.insert(0, str(HERE))
    import andes_oracle  # the time-domain oracle's system builder (same directory)

    andes, _ = andes_oracle._import_andes()
    andes_oracle._quiet(andes)
    ss = andes_oracle.build_system(andes, {**spec, "events": []})
    if "pflow_tol" in spec:
        ss.PFlow.config.tol = float(spec["pflow_tol"])
    ss.PFlow.run()
    if not ss.PFlow.converged:
        raise RuntimeError("ANDES power flow did not converge")
    # EIG's own pre-check initializes TDS and takes one step (it needs the Jacobians); at the
    # initialized equilibrium the step changes nothing
    t0 = time.perf_counter()
    if not ss.EIG.run():
        raise RuntimeError("ANDES EIG failed")
    wall = time.perf_counter() - t0
    fd_change = np.nan
    if spec.get("fd_rows"):
        fd_change = _eig_with_fd_rows(ss, spec["fd_rows"])
    return {
        "fd_rows_max_change": fd_change,
        "mu": np.asarray(ss.EIG.mu, dtype=complex),
        "pfactors": np.asarray(ss.EIG.pfactors, dtype=float),
        "right": np.asarray(ss.EIG.N, dtype=complex),
        "left": np.asarray(ss.EIG.W, dtype=complex),
        "x_name": np.array([str(n) for n in ss.EIG.x_name]),
        "x_machine": _state_machines(ss),
        "As": np.asarray(ss.EIG.As, dtype=float),
        "init_residual": float(np.max(np.abs(np.asarray(ss.dae.f, dtype=float)))),
        "timing_eig": float(getattr(ss.EIG, "exec_time", wall)),
        "andes_version": andes.__version__,
    }


def _eig_with_fd_rows(ss: Any, models: list[str], eps: float = 1e-6) -> float:
    """EIG again with the Jacobian rows of the named models' variables replaced by central
    differences (step eps) of ANDES's own residual at the equilibrium, the rest of its
    analytic Jacobian and its own reduction kept. The largest change made to those rows.

    Why: ANDES 2.0's analytic Jacobian of ESST3A leaves out the compound source's dependence
    on the stator (its V_E = VB_x and I_N = IN rows have 0 where the derivatives by the
    machine's v_d, v_q, I_d, I_q are up to 3.5 on IEEE 14), while its residual, which the
    time-domain comparison checks, has it. A Jacobian error does not move ANDES's converged
    time-domain steps, but it is EIG's matrix."""
    dae, models_tds = ss.dae, ss.exist.pflow_tds
    n, m = dae.n, dae.m
    z0 = np.concatenate([np.array(dae.x, dtype=float), np.array(dae.y, dtype=float)])

    def residual(z: np.ndarray) -> np.ndarray:
        dae.x[:], dae.y[:] = z[:n], z[n:]
        ss.vars_to_models()
        ss.TDS.fg_update(models_tds)
        return np.concatenate([np.array(dae.f, dtype=float), np.array(dae.g, dtype=float)])

    names = [str(v) for v in dae.x_name] + [str(v) for v in dae.y_name]
    rows = np.array([i for i, nm in enumerate(names) if any(f" {md} " in f" {nm} "
                                                             for md in models)], dtype=int)
    if rows.size == 0:
        raise RuntimeError(f"no ANDES variables of {models}")
    jac = np.block([[_dense(dae.fx), _dense(dae.fy)], [_dense(dae.gx), _dense(dae.gy)]])
    fd = np.empty((rows.size, n + m))
    for k in range(n + m):
        step = np.zeros(n + m)
        step[k] = eps
        fd[:, k] = (residual(z0 + step)[rows] - residual(z0 - step)[rows]) / (2 * eps)
    residual(z0)  # the equilibrium's values and flags back
    change = float(np.max(np.abs(jac[rows] - fd)))
    jac[rows] = fd
    dae.fx, dae.fy = _sparse(jac[:n, :n]), _sparse(jac[:n, n:])
    dae.gx, dae.gy = _sparse(jac[n:, :n]), _sparse(jac[n:, n:])
    ss.EIG.calc_As()
    ss.EIG.mu, ss.EIG.pfactors, ss.EIG.N, ss.EIG.W = ss.EIG.calc_pfactor()
    return change


def _dense(mat: Any) -> np.ndarray:
    out = np.zeros(mat.size)
    np.add.at(out, (np.array(mat.I, dtype=int).ravel(), np.array(mat.J, dtype=int).ravel()),
              np.array(mat.V, dtype=float).ravel())
    return out


def _sparse(a: np.ndarray) -> Any:
    from kvxopt import spmatrix

    i, j = np.nonzero(a)
    return spmatrix(a[i, j].tolist(), i.tolist(), j.tolist(), a.shape)


def _state_machines(ss: Any) -> np.ndarray:
    """Per EIG state (EIG.x_name order), its machine as "bus/PSS-E id" ("" for none): a
    machine's own states, an exciter's or governor's through its ``syn`` parameter, a
    stabilizer's through its exciter's (``avr``)."""
    machine: dict[Any, str] = {}  # synchronous machine idx -> "bus/id"
    for name in ("GENROU", "GENCLS"):
        mdl = getattr(ss, name, None)
        if mdl is None or not mdl.n:
            continue
        for idx, bus, sub in zip(mdl.idx.v, mdl.bus.v, mdl.subidx.v, strict=True):
            machine[idx] = f"{int(bus)}/{str(sub or '').strip()}"
    syn_of: dict[Any, Any] = {}  # an exciter's idx -> its machine's (a stabilizer's `avr`)
    for mdl in ss.models.values():
        if mdl.n and "syn" in mdl.params:
            syn_of.update(zip(mdl.idx.v, mdl.syn.v, strict=True))
    owner: dict[int, str] = {}  # DAE x address -> "bus/id"
    for mdl in ss.models.values():
        if not mdl.n or not mdl.states:
            continue
        if "syn" in mdl.params:
            syn = mdl.syn.v
        elif "avr" in mdl.params:
            syn = [syn_of.get(a) for a in mdl.avr.v]
        else:
            syn = mdl.idx.v
        for var in mdl.states.values():
            for addr, s in zip(var.a, syn, strict=True):
                owner[int(addr)] = machine.get(s, "")
    where = {str(n): i for i, n in enumerate(ss.dae.x_name)}
    return np.array([owner.get(where[str(n)], "") for n in ss.EIG.x_name])


def main() -> int:
    logging.basicConfig(level=logging.INFO, format="%(name)s %(levelname)s %(message)s")
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("input", type=Path, help="input JSON (scripts/andes_oracle.py schema)")
    parser.add_argument("output", type=Path, help="output npz")
    args = parser.parse_args()
    out = run_eig(json.loads(args.input.read_text()))
    np.savez(args.output, **out)
    log.info("wrote %s (%d eigenvalues)", args.output, len(out["mu"]))
    return 0


# ------------------------------------------------------------------ from the product's venv
class EigOracleError(RuntimeError):
    """The ANDES EIG oracle could not run (the message says why)."""


EIG_CASES = ("classical", "two-axis", "two-axis-exciters")


def eig_spec(sim: Any, case: str) -> dict[str, Any]:
    """The oracle's input for a product Simulator ``sim`` (spm_sim.simulator) at t = 0:
    "classical": GENCLS; "two-axis": GENROU with T''_d0 = T''_q0 = 0 (ANDES's EIG folds the
    zero-time-constant states into the algebraic part: GENROU's zero-sub-transient limit,
    the two-axis model), constant E_fd; "two-axis-exciters": the same with IEEEX1 on DC1C
    units and EXAC4 on AC4C units, the product's K_E and T_R (0 is folded too)."""
    sys.path.insert(0, str(HERE))
    import andes_env

    if case == "classical":
        spec = andes_env.classical_spec(sim.case, sim.dyn, [], 0.01, 1.0)
    elif case == "two-axis":
        spec = andes_env.two_axis_limit_spec(sim.case, sim.dyn, [], 0.01, 1.0, t2=0.0)
    elif case == "two-axis-exciters":
        spec = andes_env.genrou_spec(sim.case, sim.dyn, [], 0.01, 1.0,
                                     ke=andes_env.effective_ke(sim))
        mach = spec["machines"]
        x2 = 0.7 * np.minimum(np.asarray(mach["xd1"]), np.asarray(mach["xq1"]))
        m = len(x2)
        mach.update({"xd2": x2.tolist(), "xq2": x2.tolist(), "xl": (0.5 * x2).tolist(),
                     "Td20": [0.0] * m, "Tq20": [0.0] * m})
        for exc in spec["exciters"]:
            exc["params"]["TR"] = float(sim.dyn.exciter_params[exc["machine"]].get("T_R", 0))
    else:
        raise ValueError(f"case {case!r} not one of {EIG_CASES}")
    spec["pflow_tol"] = 1e-12
    return spec


def files_eig_spec(raw: Path, dyr: Path, case: Any, load_model: dict | None = None,
                   fd_rows: tuple[str, ...] = ()) -> dict[str, Any]:
    """The oracle's input for a PSS/E raw and dyr file that ANDES reads with its own parsers
    and dyr mapping (andes_env.files_spec, andes_oracle.build_from_files: the same files as
    the product's ``dynamics: dyr`` scenario), at the power-flow operating point."""
    sys.path.insert(0, str(HERE))
    import andes_env

    spec = andes_env.files_spec(raw, dyr, case, [], 0.01, 1.0, load_model=load_model)
    spec["pflow_tol"] = 1e-12
    if fd_rows:
        spec["fd_rows"] = list(fd_rows)
    return spec


def run_eig_oracle(spec: dict[str, Any], workdir: Path, timeout: float = 600.0
                   ) -> dict[str, Any]:
    """Run this script on ``spec`` in the ANDES venv; its npz as a dict."""
    sys.path.insert(0, str(HERE))
    import andes_env

    python = andes_env.ensure_andes_env()
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    spec_path, out_path = workdir / "andes_eig_input.json", workdir / "andes_eig_output.npz"
    spec_path.write_text(json.dumps(spec))
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([str(python), str(Path(__file__).resolve()), str(spec_path),
                               str(out_path)], capture_output=True, text=True, timeout=timeout,
                              check=False)
    except subprocess.TimeoutExpired as exc:
        raise EigOracleError(f"ANDES EIG took more than {timeout} s") from exc
    if proc.returncode != 0 or not out_path.exists():
        raise EigOracleError(f"andes_eig_oracle.py failed (rc={proc.returncode}):\n"
                             f"{proc.stderr[-4000:]}")
    with np.load(out_path) as data:
        out = {k: data[k] for k in data.files}
    out["process_wall"] = time.perf_counter() - t0
    out["stderr"] = proc.stderr
    return out


if __name__ == "__main__":
    sys.exit(main())
