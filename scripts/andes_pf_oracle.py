#!/usr/bin/env python3
"""ANDES's power flow of case files as ANDES itself reads them: the oracle of the case readers.

Two roles, like ``scripts/andes_eig_oracle.py``:
- inside the ANDES venv (never imported by the product):
      .venv-andes/bin/python scripts/andes_pf_oracle.py OUTPUT.json FILE [FILE ...]
      .venv-andes/bin/python scripts/andes_pf_oracle.py --cases   # ANDES's case folder
  loads each file with ANDES's own parser (``andes.load``: PSS/E raw through andes.io.psse,
  MATPOWER .m through andes.io.matpower), solves ANDES's Newton power flow (PFlow) to 1e-12 pu
  and writes each bus's number, |V| and angle (rad). Two settings make ANDES solve the same
  equations as MATPOWER and the product: ANDES's Line adds 1e-8 to r and x in its series
  admittance (y_hk = 1/((r + 1e-8) + j (x + 1e-8)), andes/models/line/line.py), which is
  subtracted again after the per-unit conversion (as scripts/andes_oracle.py does); and
  PQ.pq2z = 0 keeps every load constant-power whatever the voltage.
- from the product's venv: ``andes_case_dir()`` is the folder of ANDES's shipped cases;
  ``run_pf_oracle(files, workdir) -> dict[str, dict]`` runs the above in a subprocess of the
  ANDES venv (``andes_env.ensure_andes_env``) and reads its output: per file
  {bus: [...], vm: [...], va: [...], iterations, converged}.
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
from pathlib import Path
from typing import Any

log = logging.getLogger("andes_pf_oracle")

ANDES_LINE_REGULARIZATION = 1e-8
PF_TOL = 1e-12
# a large case's mismatch cannot reach PF_TOL (round-off of sums of tens of thousands of pu:
# the GB network's stalls near 5e-11): its power flow is solved again to this tolerance
PF_TOL_LARGE = 1e-9


def solve(andes: Any, path: str) -> dict:
    ss = andes.load(path, setup=False, no_output=True, default_config=True)
    if ss is None:
        raise RuntimeError(f"ANDES could not read {path}")
    ss.PQ.config.pq2z = 0
    ss.setup()
    ss.Line.r.v[:] -= ANDES_LINE_REGULARIZATION
    ss.Line.x.v[:] -= ANDES_LINE_REGULARIZATION
    ss.PFlow.config.max_iter = 30
    for tol in (PF_TOL, PF_TOL_LARGE):
        ss.PFlow.config.tol = tol
        ss.PFlow.run()
        if ss.PFlow.converged:
            break
    return {"bus": [int(b) for b in ss.Bus.idx.v], "vm": ss.Bus.v.v.tolist(),
            "va": ss.Bus.a.v.tolist(), "iterations": int(ss.PFlow.niter),
            "converged": bool(ss.PFlow.converged), "tol": tol}


def _main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", action="store_true", help="print ANDES's case folder")
    ap.add_argument("output", nargs="?")
    ap.add_argument("files", nargs="*")
    args = ap.parse_args(argv)
    import andes  # only importable in .venv-andes

    if args.cases:
        sys.stdout.write(str(Path(andes.__file__).parent / "cases"))
        return 0
    andes.config_logger(stream_level=logging.WARNING)
    out = {f: solve(andes, f) for f in args.files}
    Path(args.output).write_text(json.dumps(out))
    return 0


# ------------------------------------------------------------------ product side
def _python() -> Path:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import andes_env

    python = andes_env.ensure_andes_env()
    andes_env.prepare_oracle()
    return python


def andes_case_dir() -> Path:
    """The folder of the cases ANDES's pip package ships (ieee14/, kundur/, matpower/, ...)."""
    proc = subprocess.run([str(_python()), __file__, "--cases"], capture_output=True,
                          text=True, timeout=300, check=True)
    return Path(proc.stdout.strip())


def run_pf_oracle(files: list[str | Path], workdir: Path) -> dict[str, dict]:
    """ANDES's power flow of each file, keyed by the file's path as given."""
    out = Path(workdir) / "andes_pf.json"
    proc = subprocess.run([str(_python()), __file__, str(out), *map(str, files)],
                          capture_output=True, text=True, timeout=900, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"ANDES power-flow oracle failed (rc={proc.returncode}):\n"
                           f"{proc.stderr[-3000:]}")
    return json.loads(out.read_text())


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
