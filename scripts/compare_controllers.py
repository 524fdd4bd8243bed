#!/usr/bin/env python3
"""Compare AEC, RNC and 'none' on one scenario offline (no ROS): the paper's mean errors.

Runs the scenario once per controller kind through the project's closed loop
(aec_node.closed_loop: each controller gets only its machine's measurement and its machine's
nominal parameters, as in the ROS graph), then prints, per kind, the time average and peak of
the paper's Section V mean-error signals S_ω^n, V_t^n, Q_e^n, E_fd^n and the Table II indices
OS, OF, SSE of the same outputs (spm_analysis.report.analyze_run; definitions:
docs/metrics.md): the same analysis a recorded run gets.

    .venv/bin/python scripts/compare_controllers.py config/scenarios/s2_fault_bus1.yaml \
        [--kinds aec rnc none] [--t-end 10] [--params config/controllers.yaml] [--csv out.csv]
"""

from __future__ import annotations

import argparse
import csv
import logging
import sys
import time
from pathlib import Path

import numpy as np

from aec_node.closed_loop import run_closed_loop
from spm_analysis.metrics import OUTPUTS
from spm_analysis.outputs import run_outputs
from spm_analysis.summary import analyze_run
from spm_sim.paths import config_dir
from spm_sim.scenario import load_scenario
from spm_sim.trajectory import Trajectory

LOG = logging.getLogger("compare_controllers")


def summarize(run: Trajectory, wall_s: float) -> dict[str, float | str]:
    row: dict[str, float | str] = {
        "kind": run.controller_kind, "t_reached": float(run.t[-1]),
        "diverged": (run.diverged or {}).get("reason", "")[:80],
        "max_abs_u": float(np.max(np.abs(run.u))), "wall_s": wall_s}
    summary = analyze_run(run)
    for name, series in run_outputs(run).items():
        row[f"{name}_mean"] = float(np.mean(series.mean_error))
        row[f"{name}_peak"] = float(np.max(series.mean_error))
        idx = summary.indices[name]
        row[f"{name}_os"], row[f"{name}_of"], row[f"{name}_sse"] = idx.os, idx.of, idx.sse
    return row


def print_table(rows: list[dict]) -> None:
    keys = ["kind", "t_reached", "diverged", "max_abs_u"]
    for name in OUTPUTS:
        keys += [f"{name}_{s}" for s in ("mean", "peak", "os", "of", "sse")]
    width = max(len(k) for k in keys)
    for k in keys:
        cells = []
        for r in rows:
            v = r.get(k, "")
            cells.append(f"{v:>12.4e}" if isinstance(v, float) else f"{v!s:>12.12}")
        print(f"{k:<{width}} " + " ".join(cells))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", type=Path)
    ap.add_argument("--kinds", nargs="+", action="extend", default=None,
                    help="controller kinds; repeated, they add up (default: aec rnc none)")
    ap.add_argument("--t-end", type=float, default=None, help="override the scenario horizon")
    ap.add_argument("--params", type=Path, default=config_dir() / "controllers.yaml",
                    help="ROS 2 parameters file with the controller settings")
    ap.add_argument("--csv", type=Path, default=None, help="write the summary rows here")
    args = ap.parse_args(argv)
    args.kinds = list(dict.fromkeys(args.kinds or ["aec", "rnc", "none"]))
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("aec_node").setLevel(logging.ERROR)
    sc = load_scenario(args.scenario)
    if args.t_end is not None:
        sc = sc.with_horizon(args.t_end)
    rows = []
    for kind in args.kinds:
        start = time.monotonic()
        run = run_closed_loop(sc.with_(controllers={"default": kind}), args.params)
        wall = time.monotonic() - start
        LOG.warning("%s: %.1f s wall, %s", kind, wall,
                    (run.diverged or {}).get("reason", "completed"))
        rows.append(summarize(run, wall))
    print(f"scenario {sc.name}, exciter_input {sc.exciter_input}, t_end {sc.t_end} s")
    print_table(rows)
    if args.csv:
        with args.csv.open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=sorted({k for r in rows for k in r}))
            w.writeheader()
            w.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
