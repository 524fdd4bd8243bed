#!/usr/bin/env python3
"""The current figures of docs/performance.md, measured and written in one command.

Runs the project's benchmarks, each printing its figure with a peer side by side in the same
run (ANDES on the same case, other E'_q sources, plain UDP under the same exchange, the
previous design's transport), and rewrites the table between the markers of
docs/performance.md and the README's handful of figures (the rest of both files is kept):

    .venv/bin/python scripts/perf_report.py               # quick: a few minutes on 2 cores
    .venv/bin/python scripts/perf_report.py --processes   # adds the 54-process runs (longer)
    .venv/bin/python scripts/perf_report.py --no-write    # print the table only

- ``scripts/bench_simulator.py``: the DAE step against ANDES (its venv is made on first use
  by scripts/andes_env.py; ``--no-andes`` or a failure leaves the peer out, said so);
- ``scripts/bench_estimators.py``: an AEC update per E'_q source;
- ``scripts/bench_transport.py``: the lockstep exchange alone, rclpy against plain UDP
  (8 peer processes; 54 with ``--processes``);
- ``scripts/bench_screen.py``: the screen's offline run against ANDES on one contingency, Dask's
  overhead per task and 2 workers against 1 (2 plain processes against 1 beside it);
- ``scripts/bench_runtime.py``: whole launched runs of S2 with the AEC on all 54 machines,
  interleaved: composed (one process) against its DDS transport and with recording; with
  ``--processes`` also 54 controller processes against the wait-set loop and with recording.

Figures move with the machine's load: the peer of each row ran in the same invocation, so
the ratio is the figure to read; the table's header says how loaded the machine was.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "performance.md"
BEGIN = "<!-- figures: written by scripts/perf_report.py, do not edit by hand -->"
END = "<!-- end of figures -->"
PY = ".venv/bin/python"
README = REPO / "README.md"
README_BEGIN = "<!-- headline figures: written by scripts/perf_report.py -->"
README_END = "<!-- end of headline figures -->"
Row = tuple[str, str, str, str, str]  # what, figure, peer, target, command
# the README's handful: (what, figure, peer), appended by the row builders below
HEADLINES: list[tuple[str, str, str]] = []


def run_bench(script: str, options: list[str], out: Path) -> dict | list | None:
    """Run scripts/SCRIPT with --json OUT; its figures, or None if it failed (said so)."""
    cmd = [sys.executable, str(REPO / "scripts" / script), *options, "--json", str(out)]
    print(f"... {script} {' '.join(options)}", flush=True)
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    print(proc.stdout[-4000:], end="")
    if proc.returncode != 0 or not out.exists():
        print(f"{script} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
        return None
    return json.loads(out.read_text())


def command(script: str, options: list[str]) -> str:
    return f"`{PY} scripts/{script} {' '.join(options)}`"


def median(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


def simulator_rows(tmp: Path, andes: bool) -> list[Row]:
    options = ["--h", "0.01", "--t-end", "10", "--repeat", "3",
               *([] if andes else ["--skip-andes"])]
    figures = run_bench("bench_simulator.py", options, tmp / "sim.json")
    what = "DAE step of S2 (118 buses, 54 two-axis machines + IEEE exciters), h = 10 ms"
    if not figures:
        return [(what, "failed", "", "", command("bench_simulator.py", options))]
    f = figures[0]
    ratio = f["andes_ms"] / f["product_ms"] if f["andes_ms"] else 0.0
    peer = (f"ANDES 2.0, same case: {f['andes_ms']:.2f} ms (x {ratio:.1f})"
            if f["andes_ms"] else "ANDES not run (`--no-andes` or its venv unavailable)")
    met = "met" if f["product_ms"] <= 1.5 and not f["failure"] else "missed"
    HEADLINES.append(("DAE step of S2, h = 10 ms", f"{f['product_ms']:.1f} ms",
                      f"ANDES 2.0 on the same case: {f['andes_ms']:.1f} ms"
                      if f["andes_ms"] else "ANDES not run"))
    return [(what, f"{f['product_ms']:.2f} ms wall, {f['product_cpu_ms']:.2f} ms CPU (median)",
             peer, f"≤ 1.5 ms: {met}", command("bench_simulator.py", options))]


def estimator_rows(tmp: Path) -> list[Row]:
    options = ["--t-end", "0.5", "--repeat", "3"]
    f = run_bench("bench_estimators.py", options, tmp / "est.json")
    what = "one AEC update (E'_q from the plant's state), 54 machines' streams of S2"
    if not f:
        return [(what, "failed", "", "", command("bench_estimators.py", options))]
    return [(what, f"{f['plant']['aec_update_us']:.1f} µs",
             f"algebraic E'_q {f['algebraic']['aec_update_us']:.1f} µs, "
             f"EKF {f['ekf']['aec_update_us']:.1f} µs", "",
             command("bench_estimators.py", options))]


def transport_rows(tmp: Path, peers: int) -> list[Row]:
    options = ["--peers", str(peers), "--rounds", "300", "--transports", "udp,rclpy-callback"]
    figures = run_bench("bench_transport.py", options, tmp / "transport.json")
    what = f"the lockstep exchange alone, 1 driver and {peers} peer processes (no plant, no law)"
    if not figures:
        return [(what, "failed", "", "", command("bench_transport.py", options))]
    by = {f["transport"]: f for f in figures}
    r, u = by["rclpy-callback"], by["udp"]
    return [(what, f"rclpy/Fast DDS {r['total_ms_per_round']:.2f} ms CPU per round, "
                   f"{r['rounds_per_s']:.0f} rounds/s",
             f"plain UDP {u['total_ms_per_round']:.2f} ms, {u['rounds_per_s']:.0f} rounds/s", "",
             command("bench_transport.py", options))]


def runtime_rows(tmp: Path, configs: list[str], t_end: str, repeat: str,
                 label: dict[str, str]) -> list[Row]:
    """label: configuration -> 'main' | 'peer' | 'rec' (one of each)."""
    options = ["--t-end", t_end, "--repeat", repeat, "--configs", ",".join(configs)]
    results = run_bench("bench_runtime.py", options, tmp / f"runtime_{configs[0]}.json")
    cmd = command("bench_runtime.py", options)
    role = {v: k for k, v in label.items()}
    layout = "composed (simulator + 54 controllers, one process)" if "composed" in role["main"] \
        else "54 controller processes + simulator"
    if not results:
        return [(f"S2 run, {layout}", "failed", "", "", cmd)]

    def cpu_ms(config: str) -> float:
        return median([r["cpu_us_per_step"]["total"] for r in results[config]]) / 1e3

    def rate(config: str) -> float:
        return median([r["stats"]["steps_per_s"] for r in results[config]])

    def startup(config: str) -> float:
        return median([r["stats"]["startup_s"] for r in results[config]])

    def ratios(config: str, ref: str, key) -> list[float]:
        return [key(a) / key(b) for a, b in zip(results[config], results[ref], strict=False)
                if key(b)]

    def paired(config: str, ref: str, key) -> float:
        return median(ratios(config, ref, key))

    def spread(config: str, ref: str) -> str:
        """The paired CPU ratios' range: a difference inside it is the machine's drift."""
        r = ratios(config, ref, lambda run: run["cpu_us_per_step"]["total"])
        return f"x {min(r):.2f}-{max(r):.2f} over {len(r)} pairs" if r else "no pairs"

    main, peer, rec = role["main"], role["peer"], role["rec"]
    peer_name = {"composed-dds": "through Fast DDS instead of direct routes",
                 "waitset-loop": "controllers on a wait-set loop instead of the DDS thread"}
    cpu_ratio = paired(main, peer, lambda r: r["cpu_us_per_step"]["total"])
    target = 300 if "composed" in main else 100
    met = "met" if rate(main) >= target else "missed"
    rec_cpu = paired(rec, main, lambda r: r["cpu_us_per_step"]["total"])
    rec_rate = paired(rec, main, lambda r: r["stats"]["steps_per_s"])
    short = "composed run" if "composed" in main else "54-process run"
    short_peer = {"composed-dds": "through Fast DDS", "waitset-loop": "wait-set loop"}
    HEADLINES.append((f"{short} of S2, AEC on 54 machines", f"{rate(main):.0f} lockstep steps/s",
                      f"{short_peer.get(peer, peer)}: {rate(peer):.0f} steps/s"))
    HEADLINES.append((f"recording that {short} to MCAP",
                      f"{100 * (rec_cpu - 1):+.0f} % CPU per step", "the same run unrecorded"))
    return [
        (f"S2 lockstep run, AEC, {layout}, no recording: CPU per step / steps per s / "
         "start-up to step 0",
         f"{cpu_ms(main):.1f} ms / {rate(main):.0f} steps/s / {startup(main):.1f} s",
         f"{peer_name.get(peer, peer)}: {cpu_ms(peer):.1f} ms / {rate(peer):.0f} steps/s "
         f"(the project's design x {cpu_ratio:.2f} its CPU per step, paired median; "
         f"{spread(main, peer)})",
         f"≥ {target} steps/s: {met}", cmd),
        ("the same, recording in the simulator (MCAP): its cost",
         f"CPU per step {100 * (rec_cpu - 1):+.0f} %, steps/s {100 * (rec_rate - 1):+.0f} % "
         f"({cpu_ms(rec):.1f} ms, {rate(rec):.0f} steps/s)",
         f"the same run without recording (row above), paired median ({spread(rec, main)})",
         f"≤ +10 % CPU: {'met' if rec_cpu <= 1.10 else 'missed'}", cmd),
    ]


def screen_rows(tmp: Path, andes: bool) -> list[Row]:
    options = ["--tasks", "12", *([] if andes else ["--skip-andes"])]
    f = run_bench("bench_screen.py", options, tmp / "screen.json")
    cmd = command("bench_screen.py", options)
    what = f"screen's offline run, IEEE exciters ({f['contingency'] if f else 'n-1'}, 10 s)"
    if not f:
        return [(what, "failed", "", "", cmd)]
    off, eng = f["offline"], f["engine"]
    rows: list[Row] = []
    none = off["none"]["per_cpu_s"]
    if "andes" in f:
        ratio = none / f["andes"]["per_cpu_s"]
        rows.append((what, f"{none:.2f} simulated s per CPU s",
                     f"ANDES 2.0, same contingency and h: {f['andes']['per_cpu_s']:.2f} "
                     f"(x {ratio:.2f})", f"≥ 5 x ANDES: {'met' if ratio >= 5 else 'missed'}",
                     cmd))
    else:
        rows.append((what, f"{none:.2f} simulated s per CPU s", "ANDES not run", "", cmd))
    rows.append(("screen's offline run, AEC / RNC (same contingency)",
                 f"{off['aec']['per_cpu_s']:.2f} / {off['rnc']['per_cpu_s']:.2f} simulated s "
                 "per CPU s", f"IEEE exciters {none:.2f}", "", cmd))
    rows.append(("Dask's overhead per screening task (the gap between a worker's tasks, "
                 "LocalCluster of 1 worker, 12 tasks)",
                 f"{eng['overhead_per_task_s'] * 1e3:.1f} ms ({eng['overhead_pct']:.2f} % of a "
                 "task)", f"the median task {eng['dask1_task_wall_median_s']:.2f} s; the "
                 f"screen's fixed cost {eng['fixed_per_screen_s']:.2f} s once",
                 f"≤ 2 %: {'met' if eng['overhead_pct'] <= 2 else 'missed'}", cmd))
    rows.append(("screen on 2 workers against 1 (task phase; whole run)",
                 f"x {eng['speedup_2_over_1_tasks']:.2f}; x {eng['speedup_2_over_1']:.2f}",
                 f"1 worker {eng['dask1_wall_s']:.1f} s, 2 workers {eng['dask2_wall_s']:.1f} s; "
                 f"the same tasks on 2 plain processes against 1 (no Dask): x "
                 f"{eng['speedup_2_over_1_plain']:.2f}",
                 f"≥ 1.8: {'met' if eng['speedup_2_over_1_tasks'] >= 1.8 else 'missed'}", cmd))
    return rows


def table(rows: list[Row], processes: bool) -> str:
    load = os.getloadavg()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO,
                            capture_output=True, text=True).stdout.strip() or "unknown"
    lines = [BEGIN, "",
             f"Measured at commit {commit} on {os.cpu_count()} cores, load average "
             f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1 / 5 / 15 min) when written; "
             + ("with" if processes else "without") + " the 54-process runs (`--processes`).",
             "", "| what | figure | peer, same run | target | command |",
             "|---|---|---|---|---|"]
    lines += [f"| {' | '.join(row)} |" for row in rows]
    return "\n".join([*lines, "", END])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--processes", action="store_true",
                   help="also the runs with 54 controller processes (tens of minutes)")
    p.add_argument("--no-andes", action="store_true", help="the DAE step without ANDES")
    p.add_argument("--no-write", action="store_true", help="print the table only")
    p.add_argument("--doc", type=Path, default=DOC, help="default: docs/performance.md")
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="perf_report_") as name:
        tmp = Path(name)
        rows = simulator_rows(tmp, not args.no_andes)
        rows += estimator_rows(tmp)
        rows += transport_rows(tmp, 54 if args.processes else 8)
        rows += runtime_rows(tmp, ["composed", "composed-dds", "composed+rec"], "3", "3",
                             {"composed": "main", "composed-dds": "peer",
                              "composed+rec": "rec"})
        rows += screen_rows(tmp, not args.no_andes)
        if args.processes:
            rows += runtime_rows(tmp, ["new", "waitset-loop", "new+rec"], "3", "3",
                                 {"new": "main", "waitset-loop": "peer", "new+rec": "rec"})
    text = table(rows, args.processes)
    headlines = "\n".join([README_BEGIN, "| what | figure | peer |", "|---|---|---|",
                           *(f"| {' | '.join(h)} |" for h in HEADLINES), README_END])
    print(text)
    print(headlines)
    if args.no_write:
        return 0
    for path, begin, end, new in ((args.doc, BEGIN, END, text),
                                  (README, README_BEGIN, README_END, headlines)):
        if not replace_between(path, begin, end, new):
            return 1
    return 0


def replace_between(path: Path, begin: str, end: str, new: str) -> bool:
    """Rewrite the part of PATH from the line BEGIN to the line END (both kept) as NEW."""
    doc = path.read_text()
    if begin not in doc or end not in doc:
        print(f"{path}: no markers {begin!r} ... {end!r}", file=sys.stderr)
        return False
    head, rest = doc.split(begin, 1)
    path.write_text(head + new + rest.split(end, 1)[1])
    print(f"wrote {path}")
    return True


if __name__ == "__main__":
    sys.exit(main())
