"""Realtime runs, interleaved: overruns and the lag distribution per scenario, controller kind,
recording on or off and design variant, side by side in the same session.

Each repetition runs every combination once, the variants of a combination one after the
other (so a change in the machine's load hits them alike). Variants:

- ``new``: this tree's defaults (realtime: the simulator's loop at SCHED_FIFO 50 where
  permitted);
- ``cfs``: this tree with ``--rt-priority 0`` (the default scheduler);
- ``gil``, ``cfs+gil``: with ``--gil-interval 0.0005`` (0.5 ms, Python's default 5 ms);
- ``pin``: with ``--cpus 1 --lock-memory``;
- ``previous``: an earlier tree (``--previous DIR``, made with
  ``git archive <commit> | tar -x -C DIR``), run with this venv (PYTHONPATH=DIR).

Each run's steal column is the CPU time the hypervisor took from this virtual machine's CPUs
during it (/proc/stat), which no setting inside the machine prevents. Each run's figures come
from its summary line (``realtime: N overruns, lag p50 ...``), which
every version prints; this tree's runs also leave a step trace (``--traces DIR``, read with
scripts/realtime_trace.py). ``--histogram PNG`` draws the lag histograms of this tree's runs
of the first repetition. ``--processes`` runs the 54 controller processes instead of the
composed process; ``--dt-control`` a list of control periods (a copy of each scenario with
that dt_control) to find the shortest one that holds.

    .venv/bin/python scripts/bench_realtime.py [--scenarios s1,s2,s3] [--kinds aec,rnc,none]
        [--record on,off] [--variants new,fifo,previous --previous DIR] [--t-end 10]
        [--repeat 1] [--processes] [--dt-control 0.01,0.02] [--traces DIR] [--json FILE]
        [--histogram PNG]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = {"s1": "s1_line_outage", "s2": "s2_fault_bus1", "s3": "s3_multiple_faults"}
VARIANTS = {"new": [], "cfs": ["--rt-priority", "0"],
            "cfs+gil": ["--rt-priority", "0", "--gil-interval", "0.0005"],
            "gil": ["--gil-interval", "0.0005"],
            "pin": ["--cpus", "1", "--lock-memory"],
            "previous": []}
SUMMARY = re.compile(r"realtime: (\d+) overruns, lag p50 ([\d.]+) ms, p99 ([\d.]+) ms, "
                     r"p99.9 ([\d.]+) ms, max lag ([\d.]+) ms")
FIELDS = ("overruns", "p50", "p99", "p99.9", "max")
TICK_MS = 1e3 / os.sysconf("SC_CLK_TCK")


def steal_ms() -> float:
    """CPU time the hypervisor gave other guests while this machine's CPUs wanted it
    (/proc/stat 'steal', all CPUs): a run's stalls that no setting here can prevent."""
    fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
    return float(fields[8]) * TICK_MS if len(fields) > 8 else float("nan")


def scenario_file(name: str, dt_control: float | None, workdir: Path) -> str:
    """The shipped scenario, or a copy of it with another control period."""
    if dt_control is None:
        return name
    doc = yaml.safe_load((REPO / "config" / "scenarios" / f"{name}.yaml").read_text())
    doc["dt_control"] = dt_control
    doc["name"] = f"{name}_dt{round(dt_control * 1e3)}ms"
    path = workdir / f"{doc['name']}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def one_run(args: argparse.Namespace, scenario: str, kind: str, record: bool, variant: str,
            tag: str, workdir: Path) -> dict:
    previous = variant == "previous"
    if previous and args.previous is None:
        raise SystemExit("variant previous needs --previous DIR")
    cmd = [sys.executable, "-m", "spm_runtime.launcher", scenario, "--controller", kind,
           "--mode", "realtime", "--t-end", str(args.t_end), "--log-dir",
           str(workdir / f"{tag}.logs"), *VARIANTS[variant]]
    cmd += [] if args.processes else ["--composed"]
    cmd += ["--output", str(workdir / f"{tag}.mcap")] if record else ["--no-record"]
    trace = None
    if not previous and args.traces is not None:
        trace = args.traces / f"{tag}.csv"
        cmd += ["--trace", str(trace)]
    env = dict(os.environ)
    if previous:
        env["PYTHONPATH"] = str(args.previous)
    stolen = steal_ms()
    done = subprocess.run(cmd, env=env, cwd=args.previous if previous else REPO,
                          capture_output=True, text=True, timeout=900)
    stolen = steal_ms() - stolen
    found = SUMMARY.search(done.stdout)
    if done.returncode != 0 or found is None:
        raise SystemExit(f"{tag} failed (exit {done.returncode}):\n{done.stdout[-2000:]}"
                         f"{done.stderr[-2000:]}")
    figures = dict(zip(FIELDS, (int(found[1]), *map(float, found.groups()[1:])), strict=True))
    return {"tag": tag, "trace": str(trace) if trace else None, "steal_ms": stolen, **figures}


def table(results: list[dict]) -> str:
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        groups.setdefault((r["scenario"], r["kind"], r["record"], r["variant"]), []).append(r)
    lines = ["| scenario | kind | recording | variant | runs | overruns | lag p50 ms | p99 ms "
             "| p99.9 ms | max ms | steal ms |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for (scenario, kind, record, variant), runs in groups.items():
        cells = [f"{sum(r['overruns'] for r in runs)}"]
        for name in FIELDS[1:]:  # the median over runs, and the worst run in brackets
            values = [r[name] for r in runs]
            cells.append(f"{np.median(values):.2f}" + (f" ({max(values):.2f})"
                                                        if len(values) > 1 else ""))
        cells.append("/".join(f"{r['steal_ms']:.0f}" for r in runs))  # each run's
        lines.append(f"| {scenario} | {kind} | {'on' if record else 'off'} | {variant} | "
                     f"{len(runs)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenarios", default="s2", help=f"of {','.join(SCENARIOS)}")
    p.add_argument("--kinds", default="aec,rnc,none")
    p.add_argument("--record", default="on,off")
    p.add_argument("--variants", default="new,cfs", help=f"of {','.join(VARIANTS)}")
    p.add_argument("--previous", type=Path, default=None)
    p.add_argument("--t-end", type=float, default=10.0)
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--processes", action="store_true",
                   help="a controller process per machine (default: the composed process)")
    p.add_argument("--dt-control", default="", help="control periods, s, comma-separated")
    p.add_argument("--traces", type=Path, default=None)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--histogram", type=Path, default=None)
    args = p.parse_args(argv)
    variants = args.variants.split(",")
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise SystemExit(f"unknown variants {unknown}")
    if args.traces is not None:
        args.traces.mkdir(parents=True, exist_ok=True)
    periods = [float(x) for x in args.dt_control.split(",") if x] or [None]
    combos = list(itertools.product(args.scenarios.split(","), args.kinds.split(","),
                                    [r == "on" for r in args.record.split(",")], periods))
    results: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="bench_realtime_") as tmp:
        workdir = Path(tmp)
        total, began = args.repeat * len(combos) * len(variants), time.monotonic()
        for rep in range(args.repeat):
            for short, kind, record, period in combos:
                scenario = scenario_file(SCENARIOS[short], period, workdir)
                label = short + (f"@{period * 1e3:g}ms" if period else "")
                for variant in variants:
                    tag = f"{label}_{kind}_{'rec' if record else 'norec'}_{variant}_{rep}"
                    r = one_run(args, scenario, kind, record, variant, tag, workdir)
                    r.update(scenario=label, kind=kind, record=record, variant=variant, rep=rep)
                    results.append(r)
                    done = len(results)
                    eta = (time.monotonic() - began) / done * (total - done)
                    print(f"[{done}/{total}, ETA {eta:.0f} s] {tag}: {r['overruns']} overruns, "
                          f"p99 {r['p99']:.2f} ms, max {r['max']:.2f} ms, steal "
                          f"{r['steal_ms']:.0f} ms", flush=True)
    print(f"\nrealtime, {args.t_end:g} s each, "
          f"{'54 controller processes' if args.processes else 'composed'}; load at the end "
          f"{os.getloadavg()[0]:.2f}\n")
    print(table(results))
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    if args.histogram:
        traces = [Path(r["trace"]) for r in results if r["trace"] and r["rep"] == 0]
        subprocess.run([sys.executable, str(REPO / "scripts" / "realtime_trace.py"),
                        *map(str, traces), "--histogram", str(args.histogram)], check=True,
                       stdout=subprocess.DEVNULL)
        print(f"\nhistogram: {args.histogram}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
