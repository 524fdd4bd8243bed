#!/usr/bin/env python3
"""How the AEC's output limit trades first-swing stability against damping: candidate limit
settings screened against the IEEE exciters on one half of the n-1 set, judged on the other.

Usage (from the product's venv):
    .venv/bin/python scripts/tune_limits.py --split train                  # about 15 min on 2 cores
    .venv/bin/python scripts/tune_limits.py --split test --candidates band boost
    .venv/bin/python scripts/tune_limits.py --split train --load-scales 0.8 1.2 --candidates boost
    .venv/bin/python scripts/tune_limits.py --list

Each candidate is config/controllers.yaml with its `limit` group set as the candidate says
(CANDIDATES below; docs/controllers.md, "Output limits"). For every contingency of the half
(`spm_aec screen --split`, seed 30) and every load scale, the screen's task (spm_analysis.
screen_task: the fixed-clearing run, the CCT bisection) runs with the IEEE exciters alone and
with the AEC at each candidate, on Dask (spm_analysis.screen_engine), the results kept in
--store so that a rerun computes only what is missing. Per candidate the comparison with the
IEEE exciters the screen's report makes (spm_analysis.screen_report.comparison): how many
critical clearing times are shorter by more than the tolerance, the median and worst ΔCCT,
how often σ_env is better, stability lost where the exciters keep it. A candidate `meets` the
goal when no CCT is shorter than the exciters' by more than the bisection's tolerance (5 ms:
a difference of one tolerance is within what the bisection resolves), none loses
synchronism where they keep it, σ_env is better on at least 90 % of the contingencies, and
the closed loop's least-damped electromechanical ζ sampled at the control period (`spm_aec
eig`, docs/small_signal.md) is not below the exciters'. The limits do not change that ζ (u = 0
inside them at the equilibrium); the AEC's own parameters (the c1 candidates) do.

Writes OUT/limit_modes.csv (a row per split, load scale and candidate; the rows of other
splits and scales already there are kept) and OUT/limit_modes_<split>.png (median σ_env
against the median ΔCCT of the faults whose CCT is below the bracket's end, and against the
worst ΔCCT), and prints the table. The script prints figures; it asserts nothing.
"""

from __future__ import annotations

import argparse
import copy
import csv
import functools
import json
import logging
import math
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import yaml  # noqa: E402

from aec_node.settings import read_parameters_file  # noqa: E402
from spm_analysis.screen_engine import run_tasks  # noqa: E402
from spm_analysis.screen_report import REFERENCE, by_kind, comparison  # noqa: E402
from spm_analysis.screen_store import ResultStore  # noqa: E402
from spm_analysis.screen_task import ScreenOptions, ScreenTask  # noqa: E402
from spm_sim.contingencies import SPLIT_SEED, contingency_set  # noqa: E402
from spm_sim.paths import config_dir  # noqa: E402
from spm_sim.scenario import load_scenario  # noqa: E402

LOG = logging.getLogger("tune_limits")

# name -> (what it is, the parameters changed from config/controllers.yaml); each sets the
# whole limit group and the AEC's c1, so that a candidate stays the same setting when the
# shipped one changes
_FORCING = {"mode": "forcing", "forcing_v_t": 0.9, "forcing_hold_s": 0.5, "forcing_gain": 0.0}
_C1_BEFORE = {"c1": 5.0}  # the AEC's c1 chosen on S2 alone (scripts/tune_aec.py RECOMMENDED)
CANDIDATES: dict[str, tuple[str, dict[str, dict[str, Any]]]] = {
    "band": ("|u| <= 0.1 pu always (symmetric; the setting before boost), c1 = 5",
             {"limit": _FORCING | {"mode": "symmetric"}, "aec": _C1_BEFORE}),
    "forcing": ("|u| <= 0.1, up to the ceiling while V_t < 0.9 V_t0 and 0.5 s after, c1 = 5",
                {"limit": _FORCING, "aec": _C1_BEFORE}),
    "boost": ("forcing, and u >= 50 (V_t0 - V_t) while forcing (a regulator's demand), c1 = 5",
              {"limit": _FORCING | {"forcing_gain": 50.0}, "aec": _C1_BEFORE}),
    "boost_long": ("forcing below 0.95 V_t0 and 1 s after, u >= 50 (V_t0 - V_t) meanwhile, "
                   "c1 = 5",
                   {"limit": _FORCING | {"forcing_v_t": 0.95, "forcing_hold_s": 1.0,
                                         "forcing_gain": 50.0}, "aec": _C1_BEFORE}),
    "boost_200": ("forcing, and u >= 200 (V_t0 - V_t) while forcing (AC4C's K_A), c1 = 5",
                  {"limit": _FORCING | {"forcing_gain": 200.0}, "aec": _C1_BEFORE}),
    "ceiling": ("the unit's own field-voltage floor and ceiling, always, c1 = 5",
                {"limit": _FORCING | {"mode": "ceiling"}, "aec": _C1_BEFORE}),
    "boost_c1_20": ("boost, and the AEC's c1 = 20",
                    {"limit": _FORCING | {"forcing_gain": 50.0}, "aec": {"c1": 20.0}}),
    "boost_c1_30": ("boost, and the AEC's c1 = 30",
                    {"limit": _FORCING | {"forcing_gain": 50.0}, "aec": {"c1": 30.0}}),
}
SHIPPED = "boost_c1_20"  # the candidate config/controllers.yaml holds (docs/controllers.md)
SCENARIO = "s2_fault_bus1"
SET = "n-1"
SIGMA_SHARE = 0.9  # `meets`: sigma_env better than the exciters' on at least this share
COLUMNS = ["split", "load_scale", "candidate", "description", "contingencies", "faults",
           "cct_shorter", "cct_longer", "median_dcct_ms", "worst_dcct_ms", "worst_contingency",
           "informative", "informative_median_dcct_ms", "sigma_better", "damped_both",
           "sigma_env_median", "sigma_env_median_ieee", "zeta_min_median",
           "zeta_min_median_ieee",
           "unstable_where_ieee_stable", "stable_where_ieee_not", "efd_effort_median",
           "eig_zeta", "eig_zeta_sampled", "eig_zeta_ieee", "meets"]


def candidate_parameters(base: dict[str, Any], changes: dict[str, dict[str, Any]]) -> dict:
    """config/controllers.yaml's document with the candidate's groups changed (every node)."""
    doc = copy.deepcopy(base)
    params = doc["/**"]["ros__parameters"]
    for group, values in changes.items():
        params.setdefault(group, {}).update(values)
    return doc


def _median(values: list[float]) -> float:
    finite = sorted(v for v in values if math.isfinite(v))
    if not finite:
        return math.nan
    mid = len(finite) // 2
    return finite[mid] if len(finite) % 2 else 0.5 * (finite[mid - 1] + finite[mid])


def least_damped_zeta(parameters: dict | None, kind: str, load_scale: float
                      ) -> tuple[float, float]:
    """The least-damped electromechanical mode's ζ of the closed loop at the operating point,
    continuous and sampled at the control period (`spm_aec eig`, docs/small_signal.md)."""
    with tempfile.TemporaryDirectory() as tmp:
        params = Path(tmp) / "controllers.yaml"
        params.write_text(yaml.safe_dump(parameters or {}))
        scenario = Path(tmp) / "scenario.yaml"
        doc = load_scenario(SCENARIO).with_(load_scale=load_scale).to_document()
        scenario.write_text(yaml.safe_dump(doc))
        subprocess.run([sys.executable, "-m", "spm_analysis.cli", "eig", str(scenario),
                        "--controller", kind, "--params", str(params), "--out", tmp],
                       check=True, capture_output=True, cwd=REPO)
        result = json.loads((Path(tmp) / "eig.json").read_text())

    def least(modes: list[dict]) -> float:
        return min(m["damping_ratio"] for m in modes if m["electromechanical"])
    return least(result["modes"]), least(result["sampled"]["modes"])


@functools.cache
def ieee_zeta_sampled(load_scale: float) -> float:
    """The IEEE exciters' least-damped sampled ζ at this loading: the same for every
    candidate, so computed once."""
    return least_damped_zeta(None, "none", load_scale)[1]


def candidate_row(name: str, rows: list[dict], reference: list[dict], options: ScreenOptions,
                  split: str, load_scale: float, parameters: dict) -> dict[str, Any]:
    table = by_kind(reference) | {"aec": by_kind(rows).get("aec", {})}
    c = comparison("aec", table, options.cct_tol, options.cct_bracket[1])
    mine = list(table["aec"].values())
    within_tol = all(d >= -options.cct_tol * (1 + 1e-9) for d in c["diff"].values())
    zeta, zeta_sampled = least_damped_zeta(parameters, "aec", load_scale)
    zeta_ieee = ieee_zeta_sampled(load_scale)
    meets = (within_tol and c["stable_ref_not_here"] == 0
             and c["damped_both"] > 0 and c["sigma_better"] >= SIGMA_SHARE * c["damped_both"]
             and zeta_sampled >= zeta_ieee - 1e-4)
    return {
        "split": split, "load_scale": load_scale, "candidate": name,
        "description": CANDIDATES[name][0], "contingencies": c["common"],
        "faults": c["faults"], "cct_shorter": c["cct_shorter"], "cct_longer": c["cct_longer"],
        "median_dcct_ms": 1e3 * c["median_diff"], "worst_dcct_ms": 1e3 * c["worst_diff"],
        "worst_contingency": c["worst"] or "", "informative": c["informative"],
        "informative_median_dcct_ms": 1e3 * c["informative_median_diff"],
        "sigma_better": c["sigma_better"], "damped_both": c["damped_both"],
        "sigma_env_median": _median([r["sigma_env"] for r in mine]),
        "sigma_env_median_ieee": _median([r["sigma_env"] for r in table[REFERENCE].values()]),
        "zeta_min_median": _median([r["zeta_min"] for r in mine]),
        "zeta_min_median_ieee": _median([r["zeta_min"] for r in table[REFERENCE].values()]),
        "unstable_where_ieee_stable": c["stable_ref_not_here"],
        "stable_where_ieee_not": c["stable_here_not_ref"],
        "efd_effort_median": _median([r["efd_effort"] for r in mine]),
        "eig_zeta": zeta, "eig_zeta_sampled": zeta_sampled, "eig_zeta_ieee": zeta_ieee,
        "meets": meets,
    }


def screen(args: argparse.Namespace, load_scale: float, store: ResultStore) -> list[dict]:
    """Every candidate's row at one load scale (the tasks of all of them in one engine run)."""
    base = load_scenario(SCENARIO)
    if load_scale != 1.0:
        base = base.with_(load_scale=load_scale)
    contingencies = contingency_set(SET, base).split(args.split, SPLIT_SEED).contingencies
    if args.limit:
        contingencies = contingencies[:args.limit]
    options = ScreenOptions()
    shipped = read_parameters_file(config_dir() / "controllers.yaml")
    reference = [ScreenTask(base, c, "none", shipped, options) for c in contingencies]
    parameters = {name: candidate_parameters(shipped, CANDIDATES[name][1])
                  for name in args.candidates}
    per_candidate = {name: [ScreenTask(base, c, "aec", parameters[name], options)
                            for c in contingencies] for name in args.candidates}
    tasks = reference + [t for ts in per_candidate.values() for t in ts]
    LOG.info("load scale %g: %d contingencies × (IEEE + %d candidates) = %d tasks", load_scale,
             len(contingencies), len(per_candidate), len(tasks))
    report = run_tasks(tasks, store, workers=args.workers)
    LOG.info("ran %d tasks in %.0f s wall", report.submitted, report.wall_s)
    stored = {r["key"]: r for r in store.read_rows()}

    def rows_of(ts: list[ScreenTask]) -> list[dict]:
        return [stored[t.key] for t in ts if t.key in stored]

    return [candidate_row(name, rows_of(ts), rows_of(reference), options, args.split,
                          load_scale, parameters[name]) for name, ts in per_candidate.items()]


def write_csv(path: Path, rows: list[dict]) -> list[dict]:
    """Keep the rows of other (split, load scale, candidate) triples already in the file;
    returns all the file's rows, the kept ones with their numbers read back."""
    fresh = {(r["split"], f"{r['load_scale']:g}", r["candidate"]) for r in rows}
    kept = []
    if path.exists():
        with path.open() as f:
            kept = [r for r in csv.DictReader(f)
                    if (r["split"], f"{float(r['load_scale']):g}", r["candidate"]) not in fresh]
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(kept + rows)
    return [_typed(r) for r in kept] + rows


def _number(text: str) -> float | int:
    """A CSV cell as a number; an empty cell (a column a row was written without) is NaN."""
    if not text:
        return math.nan
    try:
        return int(text)
    except ValueError:
        return float(text)


def _typed(row: dict[str, str]) -> dict[str, Any]:
    """A row read back from the CSV with its numbers and flags as such."""
    text = {"split", "candidate", "description", "worst_contingency"}
    out: dict[str, Any] = {k: v if k in text else _number(v) for k, v in row.items()
                           if k != "meets"}
    return out | {"meets": row["meets"] == "True"}


def plot(path: Path, rows: list[dict], split: str) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, column, title in ((axes[0], "informative_median_dcct_ms",
                               "median (faults below the bracket's end)"),
                              (axes[1], "worst_dcct_ms", "worst")):
        for k, r in enumerate(rows):
            marker = "o" if r["load_scale"] == 1.0 else "s"
            ax.scatter(r[column], r["sigma_env_median"], marker=marker,
                       color="tab:green" if r["meets"] else "tab:red")
            ax.annotate(f"{r['candidate']} ×{r['load_scale']:g}",
                        (r[column], r["sigma_env_median"]), fontsize=7,
                        xytext=(4, 9 * (k % 3) - 9), textcoords="offset points")
        ieee = [r["sigma_env_median_ieee"] for r in rows if r["load_scale"] == 1.0]
        ax.axhline(_median(ieee), color="0.5", lw=0.8, ls="--",
                   label="IEEE exciters' median (load 1)")
        ax.axvline(0.0, color="0.5", lw=0.8)
        ax.set_xlabel(f"{title} CCT(AEC) − CCT(IEEE), ms")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("median σ_env, 1/s (lower: better damped)")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"AEC candidates (output limit, c1), n-1 {split} half: green = meets the goal")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def print_table(rows: list[dict]) -> None:
    print("| candidate | load | faults | CCT shorter / longer | below the bracket's end: "
          "median ΔCCT ms | worst ΔCCT ms (contingency) | σ_env better | median σ_env (IEEE) |"
          " lost where IEEE holds | least-damped ζ, sampled (IEEE) | meets |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['candidate']} | {r['load_scale']:g} | {r['faults']} | {r['cct_shorter']} "
              f"/ {r['cct_longer']} | {r['informative_median_dcct_ms']:+.0f} "
              f"(of {r['informative']}) | {r['worst_dcct_ms']:+.0f} "
              f"({r['worst_contingency']}) | {r['sigma_better']} of {r['damped_both']} | "
              f"{r['sigma_env_median']:.3f} ({r['sigma_env_median_ieee']:.3f}) | "
              f"{r['unstable_where_ieee_stable']} | {r['eig_zeta_sampled']:.4f} "
              f"({r['eig_zeta_ieee']:.4f}) | {'yes' if r['meets'] else 'no'} |")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--split", choices=("train", "test"), default="train")
    p.add_argument("--candidates", nargs="+", choices=list(CANDIDATES),
                   default=list(CANDIDATES))
    p.add_argument("--load-scales", type=float, nargs="+", default=[1.0], metavar="X")
    p.add_argument("--workers", type=int, default=None, help="Dask workers (default: cores)")
    p.add_argument("--limit", type=int, default=None, help="only the first N contingencies")
    p.add_argument("--store", type=Path, default=REPO / "runs" / "tune_limits",
                   help="results kept between runs (Parquet)")
    p.add_argument("--out", type=Path, default=REPO / "docs" / "tuning")
    p.add_argument("--list", action="store_true", help="the candidates, then exit")
    p.add_argument("--plot-only", action="store_true",
                   help="run nothing: the split's figure and table from OUT/limit_modes.csv")
    args = p.parse_args()
    if args.list:
        for name, (what, changes) in CANDIDATES.items():
            print(f"{name:14s} {what}  {changes or ''}")
        return 0
    if args.plot_only:
        every = write_csv(args.out / "limit_modes.csv", [])
        rows = [r for r in every if r["split"] == args.split]
        print_table(rows)
        plot(args.out / f"limit_modes_{args.split}.png", rows, args.split)
        return 0
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("distributed").setLevel(logging.WARNING)
    store = ResultStore(args.store)
    rows = [r for scale in args.load_scales for r in screen(args, scale, store)]
    print_table(rows)
    if args.limit is None:  # a partial run does not replace the recorded figures
        every = write_csv(args.out / "limit_modes.csv", rows)
        plot(args.out / f"limit_modes_{args.split}.png",
             [r for r in every if r["split"] == args.split], args.split)
        LOG.info("wrote %s and limit_modes_%s.png", args.out / "limit_modes.csv", args.split)
    return 0


if __name__ == "__main__":
    sys.exit(main())
