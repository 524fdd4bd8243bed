"""Generate test/data/case118_pf_reference*.csv with PYPOWER's runpf (the oracle).

Usage: .venv/bin/python scripts/make_pf_reference.py
PYPOWER (test-only dependency) reproduces MATPOWER 8.1's published case118 solution
(slack 513.86 MW, losses 132.86 MW, total Qg 795.68 MVAr). runpf defaults: Newton, Q limits
not enforced; the tolerance is tightened to 1e-12 so the stored solution is exact to print.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from pypower.case118 import case118
from pypower.ppoption import ppoption
from pypower.runpf import runpf

ROOT = Path(__file__).resolve().parents[1]
OUT_BUS = ROOT / "test" / "data" / "case118_pf_reference.csv"
OUT_GEN = ROOT / "test" / "data" / "case118_pf_reference_gen.csv"


def main() -> None:
    res, ok = runpf(case118(), ppoption(VERBOSE=0, OUT_ALL=0, PF_TOL=1e-12))
    assert ok, "PYPOWER runpf did not converge"
    bus, gen, branch = res["bus"], res["gen"], res["branch"]
    losses = float(np.sum(branch[:, 13] + branch[:, 15]))  # PF + PT per branch, MW
    header = [
        "# case118 AC power flow by PYPOWER 5.1 runpf (MATPOWER defaults, PF_TOL=1e-12)",
        f"# total_pg_mw={gen[:, 1].sum():.10f} total_qg_mvar={gen[:, 2].sum():.10f} "
        f"losses_mw={losses:.10f} slack_pg_mw={gen[gen[:, 0] == 69, 1][0]:.10f}",
    ]
    with OUT_BUS.open("w", newline="") as fh:
        fh.write("\n".join(header) + "\n")
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["BUS_I", "VM", "VA_DEG"])
        for row in bus:
            w.writerow([int(row[0]), f"{row[7]:.15f}", f"{row[8]:.15f}"])
    with OUT_GEN.open("w", newline="") as fh:
        fh.write("\n".join(header) + "\n")
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["GEN_BUS", "PG_MW", "QG_MVAR"])
        for row in gen:
            w.writerow([int(row[0]), f"{row[1]:.12f}", f"{row[2]:.12f}"])


if __name__ == "__main__":
    main()
