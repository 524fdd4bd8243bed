"""The screen's report: DIR/report.md and its figures in DIR/figures/ (PNG).

Per controller kind: how many contingencies keep synchronism at the fixed clearing time, the
distribution of the critical clearing time (median, 10th percentile, the worst), the
post-fault damping (σ_env, least-damped ζ), angle excursion, voltage recovery and field
effort; against the IEEE exciters (kind none) per contingency: CCT(kind) − CCT(IEEE) and
σ_env side by side; the weakest contingencies; failed tasks and contingencies not screened.
Figures: the CCT's empirical distribution per kind, CCT(kind) − CCT(IEEE) per contingency, and
σ_env of each kind against the IEEE exciters'.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only, no display; must precede pyplot
import matplotlib.pyplot as plt
import numpy as np

from spm_analysis.figures import CONTROLLER_COLORS
from spm_analysis.outputs import CONTROLLER_LABELS
from spm_analysis.screen_task import ScreenTask

FIGURES = "figures"
REFERENCE = "none"  # the IEEE exciters alone: what every other kind is compared with
WEAKEST = 10


def _label(kind: str) -> str:
    return CONTROLLER_LABELS.get(kind, kind)


def _ms(s: float) -> str:
    return "–" if not math.isfinite(s) else f"{1e3 * s:.0f}"


def _num(x: float, fmt: str = ".3f") -> str:
    return "–" if x is None or not math.isfinite(x) else format(x, fmt)


def _finite(values: Sequence[float]) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    return a[np.isfinite(a)]


def _median(values: Sequence[float]) -> float:
    a = _finite(values)
    return float(np.median(a)) if len(a) else math.nan


def by_kind(rows: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """kind -> contingency id -> row (error rows left out)."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for r in rows:
        if not r["error"]:
            out.setdefault(r["controller"], {})[r["contingency"]] = r
    return out


def cct_value(r: dict[str, Any]) -> float:
    """The CCT as a number for statistics: a CCT below the bracket counts as 0."""
    return 0.0 if r["cct_censored"] == "below" else r["cct"]


def summary_rows(kinds: list[str], table: dict, faults: bool) -> list[str]:
    head = ("| controller | contingencies | stable at fixed clearing | CCT median ms | "
            "CCT p10 ms | worst CCT ms (contingency) | σ_env median 1/s | ζ_min median | "
            "max angle median ° | V recovery median s | field effort median pu·s |")
    lines = [head, "|---" * (head.count("|") - 1) + "|"]
    for kind in kinds:
        rs = list(table.get(kind, {}).values())
        if not rs:
            continue
        stable = sum(r["stable"] for r in rs)
        cct = [cct_value(r) for r in rs if r["is_fault"] and math.isfinite(cct_value(r))]
        worst = min((r for r in rs if r["is_fault"] and math.isfinite(cct_value(r))),
                    key=cct_value, default=None)
        above = sum(r["cct_censored"] == "above" for r in rs)
        p10 = float(np.percentile(cct, 10)) if cct else math.nan
        worst_txt = f"{_ms(cct_value(worst))} ({worst['contingency']})" if worst else "–"
        med = _ms(_median(cct)) + (f" ({above} ≥ bracket)" if above else "")
        lines.append(
            f"| {_label(kind)} | {len(rs)} | {stable} ({100 * stable / len(rs):.0f} %) | "
            f"{med if faults else '–'} | {_ms(p10) if faults else '–'} | "
            f"{worst_txt if faults else '–'} | "
            f"{_num(_median([r['sigma_env'] for r in rs]))} | "
            f"{_num(_median([r['zeta_min'] for r in rs]))} | "
            f"{_num(_median([r['max_angle_dev_deg'] for r in rs]), '.1f')} | "
            f"{_num(_median([r['v_recovery_s'] for r in rs]), '.2f')} | "
            f"{_num(_median([r['efd_effort'] for r in rs]))} |")
    return lines


def comparison(kind: str, table: dict, tol: float, hi: float) -> dict[str, Any]:
    """kind against the IEEE exciters on the contingencies both have; `informative`: the
    faults whose CCT is below the bracket's end hi with one of the two at least (where both
    are at the end, the screen says only that both clear anything it tried)."""
    mine, ref = table.get(kind, {}), table.get(REFERENCE, {})
    common = sorted(set(mine) & set(ref))
    faults = [c for c in common if mine[c]["is_fault"]
              and math.isfinite(cct_value(mine[c])) and math.isfinite(cct_value(ref[c]))]
    diff = {c: cct_value(mine[c]) - cct_value(ref[c]) for c in faults}
    informative = [c for c in faults
                   if min(cct_value(mine[c]), cct_value(ref[c])) < hi - 1e-9]
    both_damped = [c for c in common if math.isfinite(mine[c]["sigma_env"])
                   and math.isfinite(ref[c]["sigma_env"])]
    better_sigma = [c for c in both_damped if mine[c]["sigma_env"] < ref[c]["sigma_env"]]
    worst = min(diff, key=diff.get) if diff else None
    return {
        "common": len(common), "faults": len(faults),
        "cct_not_shorter": sum(d >= -tol * (1 - 1e-9) for d in diff.values()),
        "cct_shorter": sum(d < -tol * (1 - 1e-9) for d in diff.values()),
        "cct_longer": sum(d > tol * (1 + 1e-9) for d in diff.values()),
        "informative": len(informative),
        "informative_shorter": sum(diff[c] < -tol * (1 - 1e-9) for c in informative),
        "informative_longer": sum(diff[c] > tol * (1 + 1e-9) for c in informative),
        "informative_median_diff": _median([diff[c] for c in informative]),
        "median_diff": _median(list(diff.values())), "worst": worst,
        "worst_diff": diff[worst] if worst else math.nan,
        "damped_both": len(both_damped), "sigma_better": len(better_sigma),
        "stable_here_not_ref": sum(mine[c]["stable"] and not ref[c]["stable"] for c in common),
        "stable_ref_not_here": sum(ref[c]["stable"] and not mine[c]["stable"] for c in common),
        "diff": diff,
    }


# ----------------------------------------------------------------------------- figures
def plot_cct_ecdf(path: Path, kinds: list[str], table: dict) -> None:
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for kind in kinds:
        cct = np.sort([1e3 * cct_value(r) for r in table.get(kind, {}).values()
                       if r["is_fault"] and math.isfinite(cct_value(r))])
        if len(cct):
            ax.step(cct, np.arange(1, len(cct) + 1) / len(cct), where="post",
                    color=CONTROLLER_COLORS.get(kind), label=f"{_label(kind)} ({len(cct)})")
    ax.set_xlabel("critical clearing time (ms)")
    ax.set_ylabel("fraction of contingencies with CCT ≤ x")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("Critical clearing time, empirical distribution")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_cct_difference(path: Path, comparisons: dict[str, dict], tol: float) -> None:
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for kind, cmp in comparisons.items():
        d = np.sort([1e3 * v for v in cmp["diff"].values()])
        if len(d):
            ax.plot(np.arange(len(d)), d, ".", ms=3, color=CONTROLLER_COLORS.get(kind),
                    label=_label(kind))
    ax.axhspan(-1e3 * tol, 1e3 * tol, color="0.85", label=f"± tolerance ({1e3 * tol:g} ms)")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("contingencies, sorted")
    ax.set_ylabel("CCT − CCT(IEEE exciters) (ms)")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("Critical clearing time against the IEEE exciters")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_sigma(path: Path, kinds: list[str], table: dict) -> None:
    ref = table.get(REFERENCE, {})
    fig, ax = plt.subplots(figsize=(5.2, 5.0))
    lims = []
    for kind in kinds:
        if kind == REFERENCE:
            continue
        mine = table.get(kind, {})
        common = [c for c in mine if c in ref and math.isfinite(mine[c]["sigma_env"])
                  and math.isfinite(ref[c]["sigma_env"])]
        x = [ref[c]["sigma_env"] for c in common]
        y = [mine[c]["sigma_env"] for c in common]
        lims += x + y
        ax.plot(x, y, ".", ms=4, color=CONTROLLER_COLORS.get(kind), label=_label(kind))
    if lims:
        lo, hi = min(lims), max(lims)
        ax.plot([lo, hi], [lo, hi], "k-", lw=0.8, label="equal")
    ax.set_xlabel("σ_env, IEEE exciters (1/s)")
    ax.set_ylabel("σ_env, controller (1/s)")
    ax.set_title("Post-fault damping (below the line: better damped)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ----------------------------------------------------------------------------- the report
def write_report(out: Path, rows: list[dict[str, Any]], definition: dict[str, Any],
                 tasks: Sequence[ScreenTask]) -> Path:
    figures = out / FIGURES
    figures.mkdir(parents=True, exist_ok=True)
    opt = definition["options"]
    tol = float(opt["cct_tol"])
    table = by_kind(rows)
    kinds = [k for k in definition["controllers"] if k in table]
    faults = any(r["is_fault"] for r in rows) and opt["cct"]
    errors = [r for r in rows if r["error"]]
    done_keys = {r["key"] for r in rows if not r["error"]}
    missing = [t for t in tasks if t.key not in done_keys]
    engine = definition["engine"]
    kind_names = ", ".join(map(_label, definition["controllers"]))
    lines = [
        f"# Contingency screen: {definition['set']} on {definition['scenario']}", "",
        f"Made by `{definition['command']}`. {definition['contingencies']} contingencies × "
        f"{len(definition['controllers'])} controller kinds ({kind_names}); "
        f"controllers' parameters: `{Path(definition['params_file']).name}`.", "",
        f"Each contingency starts at {opt['t_start']:g} s. The damping run "
        + (f"clears a fault {1e3 * opt['t_clear']:g} ms later and "
           if any(r["is_fault"] for r in rows) else "")
        + f"runs to {opt['t_end']:g} s. "
        + (f"The critical clearing time (CCT) is bisected in [{1e3 * opt['cct_bracket'][0]:g}, "
           f"{1e3 * opt['cct_bracket'][1]:g}] ms to {1e3 * tol:g} ms, a run counting as stable "
           f"if no rotor angle leaves the centre of inertia by more than π before "
           f"{opt['cct_t_end']:g} s. " if faults else
           "No CCT search. " if opt["cct"] is False else "")
        + _no_clearing_note(rows)
        + "Definitions and defaults: docs/screening.md.", "",
    ]
    if engine.get("submitted"):
        lines += [f"Engine: {engine['engine']}, {engine['workers']} workers; "
                  f"{engine['submitted']} tasks run in {engine['wall_s']:.0f} s wall "
                  f"({engine['task_cpu_s']:.0f} s of the tasks' CPU), "
                  f"{engine['skipped']} taken from earlier results.", ""]
    lines += ["## Per controller", "", *summary_rows(kinds, table, faults), "",
              "σ_env: envelope decay rate of the machines' speeds relative to their centre of "
              "inertia after the last event (more negative: better damped); ζ_min: the "
              "least-damped significant mode; both only where the damping run kept "
              "synchronism. V recovery: from clearing until every bus is above 0.9 pu for "
              "good. Field effort: mean over machines of ∫|E_fd − E_fd(0)| dt.", ""]
    hi = float(opt["cct_bracket"][1])
    comparisons = {k: comparison(k, table, tol, hi) for k in kinds if k != REFERENCE}
    if REFERENCE in table and comparisons:
        lines += ["## Against the IEEE exciters", "",
                  "| controller | faults compared | CCT ≥ IEEE | shorter | longer | "
                  "median ΔCCT ms | faults with a CCT "
                  "below the bracket's end | of those shorter / longer | their median ΔCCT "
                  "ms | worst ΔCCT ms (contingency) | σ_env better | stable where IEEE is "
                  "not | unstable where IEEE is stable |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for kind, c in comparisons.items():
            n = max(c["faults"], 1)
            worst = f"{_ms(c['worst_diff'])} ({c['worst']})" if c["worst"] else "–"
            lines.append(
                f"| {_label(kind)} | {c['faults']} | {c['cct_not_shorter']} "
                f"({100 * c['cct_not_shorter'] / n:.0f} %) | {c['cct_shorter']} | "
                f"{c['cct_longer']} | {_ms(c['median_diff'])} | {c['informative']} | "
                f"{c['informative_shorter']} / {c['informative_longer']} | "
                f"{_ms(c['informative_median_diff'])} | {worst} | "
                f"{c['sigma_better']} of {c['damped_both']} | {c['stable_here_not_ref']} | "
                f"{c['stable_ref_not_here']} |")
        lines += ["", *verdict(comparisons, tol, definition), ""]
    if faults:
        plot_cct_ecdf(figures / "cct_ecdf.png", kinds, table)
        lines += ["![CCT distribution](figures/cct_ecdf.png)", ""]
        if comparisons and REFERENCE in table:
            plot_cct_difference(figures / "cct_difference.png", comparisons, tol)
            lines += ["![CCT against the IEEE exciters](figures/cct_difference.png)", ""]
    if REFERENCE in table and comparisons:
        plot_sigma(figures / "sigma_env.png", kinds, table)
        lines += ["![σ_env against the IEEE exciters](figures/sigma_env.png)", ""]
    lines += weakest(kinds, table, faults)
    if errors or missing or definition["skipped"]:
        lines += ["## Not screened", ""]
        lines += [f"- {r['contingency']} × {_label(r['controller'])}: task failed: "
                  f"{r['error']}" for r in errors]
        missing_ids = [f"{t.contingency.id} × {_label(t.controller)}" for t in missing
                       if t.key not in {r['key'] for r in errors}]
        if missing_ids:
            lines.append(f"- no result yet ({len(missing_ids)}): {', '.join(missing_ids[:20])}"
                         + (" ..." if len(missing_ids) > 20 else ""))
        lines += [f"- {cid}: {why}" for cid, why in definition["skipped"]]
        lines.append("")
    lines += ["Results: `results/` (Parquet, a row per contingency and controller; any "
              "Parquet reader opens the directory); the screen's definition: `screen.json`.", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    (out / "summary.json").write_text(json.dumps(
        {k: {kk: vv for kk, vv in c.items() if kk != "diff"} for k, c in comparisons.items()},
        indent=1, default=str) + "\n")
    return path


def _no_clearing_note(rows: list[dict[str, Any]]) -> str:
    """The contingencies without a clearing event (a unit or line trip, a load step): no
    fault to clear, so no CCT."""
    ids = {r["contingency"] for r in rows if not r["is_fault"]}
    if not ids:
        return ""
    which = ("None of these contingencies is a fault that is cleared"
             if len(ids) == len({r["contingency"] for r in rows}) else
             f"{len(ids)} of these contingencies have no clearing event")
    return (f"{which}: with nothing to clear, the critical clearing time does not apply "
            f"and is not searched (CCT columns empty); their damping run is the "
            f"disturbance from t_start on. ")


def verdict(comparisons: dict[str, dict], tol: float, definition: dict) -> list[str]:
    """What the screen says about the claim that the AEC keeps the system stable in large
    disturbances, in numbers."""
    out = ["What this says about stability in large disturbances (the paper claims the AEC "
           "keeps it): "]
    parts = []
    for kind, c in comparisons.items():
        if not c["faults"]:
            continue
        parts.append(
            f"with {_label(kind)} the CCT is at least the IEEE exciters' on "
            f"{c['cct_not_shorter']} of {c['faults']} faults "
            f"({100 * c['cct_not_shorter'] / c['faults']:.0f} %)"
            + (f", shorter on {c['cct_shorter']} (worst {_ms(c['worst_diff'])} ms, the "
               f"bisection's step being {1e3 * tol:g} ms)" if c["cct_shorter"] else "")
            + f"; of the "
            f"{c['informative']} faults whose CCT is below the bracket's end with either, "
            f"it is shorter on {c['informative_shorter']} and longer on "
            f"{c['informative_longer']} (median {_ms(c['informative_median_diff'])} ms); its "
            f"post-fault damping is better on {c['sigma_better']} of {c['damped_both']}"
            + (f"; it loses synchronism where the IEEE exciters do not on "
               f"{c['stable_ref_not_here']}" if c["stable_ref_not_here"] else ""))
    out[0] += "; ".join(parts) + "." if parts else (
        "no faults were compared (no CCT); damping is compared in the table above.")
    return out


def weakest(kinds: list[str], table: dict, faults: bool) -> list[str]:
    lines = ["## Weakest contingencies", ""]
    for kind in kinds:
        rs = list(table.get(kind, {}).values())
        if faults:
            ranked = sorted((r for r in rs if r["is_fault"]), key=lambda r: (
                not math.isfinite(cct_value(r)), cct_value(r)))[:WEAKEST]
            lines.append(f"{_label(kind)}: " + ", ".join(
                f"{r['contingency']} {_ms(cct_value(r))} ms"
                + (f" ({r['critical_machine']})" if r["critical_machine"] else "")
                for r in ranked))
        else:  # nothing to clear: the least damped after the disturbance
            ranked = sorted((r for r in rs if math.isfinite(r["sigma_env"])),
                            key=lambda r: -r["sigma_env"])[:WEAKEST]
            if ranked:
                lines.append(f"{_label(kind)}, least damped (σ_env 1/s): " + ", ".join(
                    f"{r['contingency']} {r['sigma_env']:.3f}" for r in ranked))
        unstable = [r["contingency"] for r in rs if not r["stable"]]
        if unstable:
            lines.append(f"{_label(kind)}, synchronism lost at the fixed clearing time "
                         f"({len(unstable)}): {', '.join(unstable[:20])}"
                         + (" ..." if len(unstable) > 20 else ""))
        lines.append("")
    return lines
