#!/usr/bin/env python3
"""Benchmark of the contingency screen: the offline runs against ANDES, and the Dask engine.

Usage (from the product's venv):
    .venv/bin/python scripts/bench_screen.py                  # all parts, about 6 minutes
    .venv/bin/python scripts/bench_screen.py --skip-andes --tasks 8
    .venv/bin/python scripts/bench_screen.py --results docs/screening/n-1/results
    .venv/bin/python scripts/bench_screen.py --json figures.json   # for scripts/perf_report.py

1. Offline speed: one contingency (default n-1:89-92:1: a fault at bus 89 cleared after
   100 ms by tripping 89-92) to 10 s, h = 10 ms, in the offline closed loop with the IEEE
   exciters (kind none), the AEC and the RNC: simulated seconds per CPU second of the whole
   run (set-up included), with the default sparse LU (KLU where kvxopt is installed) and
   with SuperLU beside it (spm_sim.sparse_lu). Beside it ANDES 2.0.0's time-domain run of
   the same contingency on the same case and h, best of --repeat as well (54 GENROU with
   the product's data, IEEEX1 / EXAC4: see scripts/bench_simulator.py for the model
   mapping), its TDS CPU only (its import, build, power flow and initialization printed
   apart).
2. The engine: the same N tasks (contingency x controller, the screen's defaults) serially in
   this process, on a LocalCluster of 1 worker and of 2 workers; the cluster's start-up
   apart. Dask's overhead per task (the gap between a worker's tasks) against the median
   task, the screen's fixed cost (once per screen), the speed-up of 2 workers over 1 (whole
   runs and task phases; `engine` says how each is measured), and beside it the same tasks
   on 2 plain processes against 1 (no Dask: what the machine gives two processes).
3. With --results DIR (a screen's Parquet results): the CPU per task over that screen and the
   wall time the screen would take on 64 cores, from its tasks' measured CPU, the per-task
   overhead and the fixed cost of part 2.
The script prints figures; it asserts nothing. The machine is shared: run the parts together,
so the figures side by side were measured at the same moment.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import logging
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from aec_node.settings import read_parameters_file  # noqa: E402
from spm_analysis.screen_engine import run_tasks  # noqa: E402
from spm_analysis.screen_store import ResultStore  # noqa: E402
from spm_analysis.screen_task import (  # noqa: E402
    ScreenOptions,
    ScreenTask,
    contingency_scenario,
    screen_contingency,
    simulate,
)
from spm_sim.contingencies import contingency_set  # noqa: E402
from spm_sim.paths import config_dir  # noqa: E402
from spm_sim.scenario import load_scenario  # noqa: E402
from spm_sim.simulator import Simulator  # noqa: E402
from spm_sim.sparse_lu import DEFAULT_BACKEND, resolve_backend  # noqa: E402

KINDS = ("none", "aec", "rnc")
CORES_PROJECTED = 64


def _load_script(name: str) -> Any:
    spec = importlib.util.spec_from_file_location(name, REPO / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def offline_speed(task_of: dict[str, ScreenTask], repeat: int, linear: str
                  ) -> dict[str, dict[str, float]]:
    out = {}
    for kind, task in task_of.items():
        base = task.base.with_(solver={**task.base.solver, "linear": linear})
        task = dataclasses.replace(task, base=base)
        cpus = []
        for _ in range(repeat):
            t0 = time.process_time()
            traj = simulate(task, task.options.t_clear, task.options.t_end)
            cpus.append(time.process_time() - t0)
        simulated = float(traj.t[-1])
        cpu = min(cpus)
        out[kind] = {"simulated_s": simulated, "cpu_s": cpu, "per_cpu_s": simulated / cpu}
    return out


def andes_speed(task: ScreenTask, repeat: int) -> dict[str, float]:
    """ANDES's TDS of the same contingency, best of ``repeat`` runs (as the product's)."""
    runs = [_andes_once(task) for _ in range(repeat)]
    return min(runs, key=lambda r: r["tds_cpu_s"])


def _andes_once(task: ScreenTask) -> dict[str, float]:
    andes_env = _load_script("andes_env")
    andes_env.prepare_oracle()
    sc = contingency_scenario(task, task.options.t_clear, task.options.t_end).with_(
        controllers={"default": "none"})
    sim = Simulator(sc)
    spec = andes_env.genrou_spec(sim.case, sim.dyn, sc.events, sc.h, sc.t_end,
                                 ke=andes_env.effective_ke(sim), load_model=sc.load_model)
    with tempfile.TemporaryDirectory() as tmp:
        res = andes_env.run_oracle(spec, Path(tmp))
    tds_cpu = float(sum(res["step_cpu"]))
    reached = float(res["t"][-1]) if len(res["t"]) else 0.0
    return {"simulated_s": reached, "tds_cpu_s": tds_cpu, "per_cpu_s": reached / tds_cpu,
            "setup_s": float(res["timing_import"] + res["timing_build"] + res["timing_pflow"]
                             + res["timing_tds_init"]), "converged": bool(res["converged"])}


def engine(tasks: list[ScreenTask]) -> dict[str, Any]:
    """Serial, then a LocalCluster of 1 and of 2 workers. The workers import the product
    before the run, counted in the cluster's start-up (once per worker); their first tasks
    (a new process's caches) are reported apart. Inside each cluster run (so that the
    machine's drift between runs does not enter them):
    - Dask's overhead per task: on one worker, the gap between one task's end and the next
      one's start (the client's arrival times less the task's own wall time; the result's
      latency cancels), median over the tasks;
    - the screen's fixed cost: the rest of the run's wall time (its keys and code digest, the
      client's connection, the first task's way in and the last result's way out), once per
      screen whatever its size;
    - 2 workers against 1: the whole runs' wall times, and the task phase's (the tasks'
      throughput, the fixed cost left out)."""
    from distributed import Client, LocalCluster

    steal_ms = _load_script("bench_realtime").steal_ms  # the hypervisor's share, per run
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        stolen = steal_ms()
        serial = run_tasks(tasks, ResultStore(Path(tmp) / "serial"), workers=0)
        out["serial_steal_s"] = (steal_ms() - stolen) / 1e3
        out["serial_wall_s"] = serial.wall_s
        out["task_cpu_mean_s"] = serial.task_cpu_s / len(tasks)
        for n in (1, 2):
            t0 = time.perf_counter()
            with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                              host="127.0.0.1", dashboard_address="127.0.0.1:0") as cluster, \
                    Client(cluster) as client:
                # a worker's imports of the product are part of its start-up, once per worker
                # (reported with it), not a cost of each task
                client.run(importlib.import_module, "spm_analysis.screen_task")
                started = time.perf_counter() - t0
                store = ResultStore(Path(tmp) / f"dask{n}")
                stolen = steal_ms()
                report = run_tasks(tasks, store, scheduler=cluster.scheduler_address)
                out[f"dask{n}_steal_s"] = (steal_ms() - stolen) / 1e3
            rows = sorted(store.read_rows(), key=lambda r: r["finished_unix"])
            out[f"dask{n}_start_s"] = started
            out[f"dask{n}_wall_s"] = report.wall_s
            out[f"dask{n}_task_wall_s"] = sum(r["wall_s"] for r in rows)
            # the task phase: the first task's start to the last result
            out[f"dask{n}_task_phase_s"] = (rows[-1]["finished_unix"]
                                            - min(r["finished_unix"] - r["wall_s"] for r in rows))
            first, gaps, last_end = {}, [], {}
            for r in rows:
                first.setdefault(r["worker"], r["wall_s"])
                if r["worker"] in last_end:
                    gaps.append(r["finished_unix"] - r["wall_s"] - last_end[r["worker"]])
                last_end[r["worker"]] = r["finished_unix"]
            out[f"dask{n}_first_task_s"] = statistics.fmean(first.values())
            out[f"dask{n}_task_wall_median_s"] = statistics.median(r["wall_s"] for r in rows)
            out[f"dask{n}_gap_median_s"] = statistics.median(gaps)
            # the workers' busy share of the task phase: below 1 by the gaps and by the
            # tail, when one worker runs the last long task while the other has none left
            out[f"dask{n}_busy"] = out[f"dask{n}_task_wall_s"] / (
                n * out[f"dask{n}_task_phase_s"])
        for n in (1, 2):  # the peer: the same tasks on n plain processes, no Dask
            out[f"plain{n}_wall_s"] = _plain_processes(tasks, n)
    n = len(tasks)
    out["speedup_2_over_1_plain"] = out["plain1_wall_s"] / out["plain2_wall_s"]
    out["overhead_per_task_s"] = out["dask1_gap_median_s"]
    out["overhead_pct"] = 100 * out["overhead_per_task_s"] / out["dask1_task_wall_median_s"]
    out["fixed_per_screen_s"] = out["dask1_wall_s"] - out["dask1_task_phase_s"]
    out["all_over_tasks_s"] = (out["dask1_wall_s"] - out["dask1_task_wall_s"]) / n
    out["speedup_2_over_1"] = out["dask1_wall_s"] / out["dask2_wall_s"]
    out["speedup_2_over_1_tasks"] = out["dask1_task_phase_s"] / out["dask2_task_phase_s"]
    return out


def _warm(_: int) -> None:
    """A pool process's imports; the pause lets every process of the pool take one."""
    importlib.import_module("spm_analysis.screen_task")
    time.sleep(0.5)


def _plain_processes(tasks: list[ScreenTask], n: int) -> float:
    """Wall time of the tasks on n fresh processes (ProcessPoolExecutor, spawn, the product
    imported before the clock starts), in submission order like the Dask runs."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn")) as pool:
        list(pool.map(_warm, range(n)))
        t0 = time.perf_counter()
        list(pool.map(screen_contingency, tasks))
        return time.perf_counter() - t0


def projection(results: Path, overhead_s: float, fixed_s: float) -> dict[str, float]:
    rows = [r for r in ResultStore(results).read_rows() if not r["error"]]
    cpu = [r["cpu_s"] for r in rows]
    total = sum(cpu) + overhead_s * len(cpu)
    return {"tasks": len(cpu), "cpu_median_s": statistics.median(cpu),
            "cpu_total_s": sum(cpu), "projected_wall_s": fixed_s + total / CORES_PROJECTED,
            "longest_task_s": max(cpu)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="s2_fault_bus1")
    p.add_argument("--contingency", default="n-1:89-92:1")
    p.add_argument("--tasks", type=int, default=12, help="engine part: tasks (default 12)")
    p.add_argument("--repeat", type=int, default=2, help="offline part: best of N")
    p.add_argument("--skip-andes", action="store_true")
    p.add_argument("--skip-engine", action="store_true")
    p.add_argument("--results", type=Path, default=None,
                   help="a screen's results directory, for the 64-core projection")
    p.add_argument("--json", type=Path, default=None, metavar="FILE",
                   help="also write the figures as JSON to FILE")
    args = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    base = load_scenario(args.scenario)
    params = read_parameters_file(config_dir() / "controllers.yaml")
    set_name = "bus-faults" if args.contingency.startswith("bus_fault") else "n-1"
    c = contingency_set(set_name, base).select([args.contingency]).contingencies[0]
    opt = ScreenOptions()
    figures: dict[str, Any] = {"contingency": c.id}
    task_of = {k: ScreenTask(base, c, k, params, opt) for k in KINDS}
    default = resolve_backend(DEFAULT_BACKEND)  # KLU where kvxopt is installed
    backends = [default, *(["superlu"] if default != "superlu" else [])]
    for linear in backends:  # "offline": the default LU; the other beside it
        key = "offline" if linear == default else f"offline_{linear}"
        figures[key] = offline_speed(task_of, args.repeat, linear)
    print(f"Offline, {c.id}, {opt.t_end:g} s at h = {base.h * 1e3:g} ms "
          f"(simulated s per CPU s, whole run, best of {args.repeat}):")
    print("  kind  " + "".join(f"{b:>16s}" for b in backends))
    for kind in KINDS:
        cells = [figures["offline" if b == default else f"offline_{b}"][kind] for b in backends]
        print(f"  {kind:5s} " + "".join(f"{f['per_cpu_s']:8.2f} ({f['cpu_s']:.2f} s)"
                                        for f in cells))
    if not args.skip_andes:
        a = andes_speed(ScreenTask(base, c, "none", params, opt), args.repeat)
        figures["andes"] = a
        print(f"  ANDES {a['per_cpu_s']:6.2f}  ({a['tds_cpu_s']:.2f} s CPU of its TDS, best of "
              f"{args.repeat}; set-up {a['setup_s']:.2f} s apart; converged {a['converged']})")
        for b in backends:
            key = "offline" if b == default else f"offline_{b}"
            ratio = figures[key]["none"]["per_cpu_s"] / a["per_cpu_s"]
            print(f"  IEEE exciters ({b}) / ANDES: x {ratio:.2f}")
    if not args.skip_engine:
        ids = [x.id for x in contingency_set("n-1", base).contingencies]
        picked = contingency_set("n-1", base).select(ids[: max(1, args.tasks // 2)])
        tasks = [ScreenTask(base, x, k, params, opt) for x in picked.contingencies
                 for k in ("none", "aec")][: args.tasks]
        e = engine(tasks)
        figures["engine"] = e
        print(f"Engine, {len(tasks)} tasks ({e['task_cpu_mean_s']:.2f} s CPU each, serial):")
        print(f"  serial {e['serial_wall_s']:.1f} s; LocalCluster 1 worker "
              f"{e['dask1_wall_s']:.1f} s (start {e['dask1_start_s']:.1f} s), 2 workers "
              f"{e['dask2_wall_s']:.1f} s (start {e['dask2_start_s']:.1f} s); the "
              f"hypervisor's steal in each run {e['serial_steal_s']:.1f} / "
              f"{e['dask1_steal_s']:.1f} / {e['dask2_steal_s']:.1f} s")
        print(f"  Dask's overhead per task {e['overhead_per_task_s'] * 1e3:.1f} ms "
              f"({e['overhead_pct']:.2f} % of the median task; the gap between a worker's "
              f"tasks, 1-worker run); the screen's fixed cost {e['fixed_per_screen_s']:.2f} s "
              f"(all of it spread over these {len(tasks)} tasks: "
              f"{e['all_over_tasks_s'] * 1e3:.0f} ms each)")
        print(f"  a worker's first task {e['dask1_first_task_s']:.2f} s against the median "
              f"{e['dask1_task_wall_median_s']:.2f} s; 2 workers x "
              f"{e['speedup_2_over_1']:.2f} over 1 (whole run), x "
              f"{e['speedup_2_over_1_tasks']:.2f} (task phase; the workers busy "
              f"{100 * e['dask2_busy']:.0f} % of it); the same tasks on 2 plain processes "
              f"against 1 (no Dask): x {e['speedup_2_over_1_plain']:.2f}")
    if args.results is not None:
        eng = figures.get("engine", {})
        pr = projection(args.results, max(eng.get("overhead_per_task_s", 0.0), 0.0),
                        eng.get("fixed_per_screen_s", 0.0))
        figures["projection"] = pr
        print(f"Screen {args.results}: {pr['tasks']} tasks, {pr['cpu_total_s']:.0f} s CPU "
              f"(median task {pr['cpu_median_s']:.1f} s, longest {pr['longest_task_s']:.1f} s);"
              f" on {CORES_PROJECTED} cores about {pr['projected_wall_s']:.0f} s wall "
              f"(no task shorter than the longest, {pr['longest_task_s']:.0f} s)")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
