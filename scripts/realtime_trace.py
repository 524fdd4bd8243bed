"""Read a realtime run's per-step trace (`spm_aec run --mode realtime --trace FILE`): the lag
distribution, what each phase costs, and the late steps with what happened in them and in the
step before (spm_runtime.step_trace names the columns).

    .venv/bin/python scripts/realtime_trace.py TRACE.csv [TRACE.csv ...] [--late-ms 1.0]
        [--histogram FIG.png]

A step starts late when the step before (its phases, then the recording's write in the
wait) ended after this step's tick, or when the process did not get the CPU at the tick
(the wait itself overslept: 'preempted' counts the involuntary context switches). For each
late step the line says which: the step before's work and flush against the period, or
neither (the wake-up was late). --histogram draws the lag histograms of the files given, one
colour a file (docs/performance.md shows one).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from spm_runtime.step_trace import PHASES, read_trace


def percentiles(values: np.ndarray) -> str:
    p = np.percentile(values, [50, 99, 99.9]) if values.size else [0.0] * 3
    top = values.max() if values.size else 0.0
    return f"p50 {p[0]:.2f}  p99 {p[1]:.2f}  p99.9 {p[2]:.2f}  max {top:.2f}"


def period_ms(trace: dict[str, np.ndarray]) -> float:
    due = trace["due"]
    return float(np.median(np.diff(due))) if due.size > 1 else float("nan")


def cause(trace: dict[str, np.ndarray], k: int, period: float) -> str:
    """Why step k started late, from the step before's row."""
    if k == 0:
        return "the first step (start-up)"
    work = sum(trace[p][k - 1] for p in PHASES)
    finished = trace["start"][k - 1] + work  # the step before's end, before the flush
    flush = trace["flush"][k]
    due = trace["due"][k]
    if finished > due:
        return f"the step before ran {work:.2f} ms (cpu {trace['cpu'][k - 1]:.2f} ms)"
    if finished + flush > due:
        return f"the recording's write took {flush:.2f} ms in the slack"
    if trace["preempted"][k] or trace["preempted"][k - 1]:
        return "the wake-up was late (the thread was preempted)"
    return "the wake-up was late"


def report(path: Path, late_ms: float) -> None:
    trace = read_trace(path)
    period = period_ms(trace)
    lag = trace["lag"]
    overruns = int(np.sum(lag >= period))
    print(f"{path}: {lag.size} steps, period {period:.2f} ms, {overruns} overruns")
    print(f"  lag, ms           {percentiles(lag)}")
    for name in (*PHASES, "flush", "cpu", "gc"):
        print(f"  {name + ', ms':17s} {percentiles(trace[name])}")
    print(f"  Newton iterations {int(trace['iterations'].sum())}, LU factorizations "
          f"{int(trace['factorizations'].sum())}, garbage collections in "
          f"{int(np.sum(trace['gc_gen'] >= 0))} steps (oldest generation "
          f"{int(trace['gc_gen'].max())}), preemptions {int(trace['preempted'].sum())}")
    late = np.flatnonzero(lag > late_ms)
    print(f"  {late.size} steps more than {late_ms:g} ms late:")
    for k in late[:40]:
        print(f"    step {int(trace['step'][k])}: {lag[k]:.2f} ms; {cause(trace, k, period)}")
    if late.size > 40:
        print(f"    ... and {late.size - 40} more")


def histogram(paths: list[Path], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.6))
    lags = [read_trace(p)["lag"] for p in paths]
    floor = 0.01  # ms: a lag below it is drawn in the first bin
    top = max(max(x.max() for x in lags), 10 * floor)
    bins = np.geomspace(floor, top * 1.05, 60)
    for path, lag in zip(paths, lags, strict=True):
        ax.hist(np.maximum(lag, floor), bins=bins, histtype="step", label=path.stem,
                linewidth=1.2)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("lag of a step's start behind its tick, ms")
    ax.set_ylabel("steps")
    ax.legend(fontsize=7)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    print(f"histogram: {out}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("traces", nargs="+", type=Path)
    p.add_argument("--late-ms", type=float, default=1.0, help="list steps later than this")
    p.add_argument("--histogram", type=Path, default=None, metavar="PNG")
    args = p.parse_args(argv)
    for path in args.traces:
        report(path, args.late_ms)
    if args.histogram:
        histogram(args.traces, args.histogram)
    return 0


if __name__ == "__main__":
    sys.exit(main())
