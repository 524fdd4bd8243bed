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
   apart. Dask's overhead per task = (wall on 1 worker - serial wall) / N, against the mean
   task; the speed-up of 2 workers over 1.
3. With --results DIR (a screen's Parquet results): the CPU per task over that screen and the
   wall time the screen would take on 64 cores, from its tasks' measured CPU and the per-task
   overhead of part 2.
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
    """Serial, then a LocalCluster of 1 and of 2 workers. Dask's overhead per task is
    measured inside the 1-worker run, so that the machine's drift between runs does not enter
    it: (the run's wall time - the sum of the tasks' own wall times) / tasks. The workers
    import the product before the run, counted in the cluster's start-up (once per worker);
    their first tasks (a new process's caches) are reported apart."""
    from distributed import Client, LocalCluster

    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        serial = run_tasks(tasks, ResultStore(Path(tmp) / "serial"), workers=0)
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
                report = run_tasks(tasks, store, scheduler=cluster.scheduler_address)
            rows = sorted(store.read_rows(), key=lambda r: r["finished_unix"])
            out[f"dask{n}_start_s"] = started
            out[f"dask{n}_wall_s"] = report.wall_s
            out[f"dask{n}_task_wall_s"] = sum(r["wall_s"] for r in rows)
            first = {}
            for r in rows:
                first.setdefault(r["worker"], r["wall_s"])
            out[f"dask{n}_first_task_s"] = statistics.fmean(first.values())
            out[f"dask{n}_task_wall_median_s"] = statistics.median(r["wall_s"] for r in rows)
    n = len(tasks)
    out["overhead_per_task_s"] = (out["dask1_wall_s"] - out["dask1_task_wall_s"]) / n
    out["overhead_pct"] = 100 * out["overhead_per_task_s"] / (out["dask1_task_wall_s"] / n)
    out["speedup_2_over_1"] = out["dask1_wall_s"] / out["dask2_wall_s"]
    return out


def projection(results: Path, overhead_s: float) -> dict[str, float]:
    rows = [r for r in ResultStore(results).read_rows() if not r["error"]]
    cpu = [r["cpu_s"] for r in rows]
    total = sum(cpu) + overhead_s * len(cpu)
    return {"tasks": len(cpu), "cpu_median_s": statistics.median(cpu),
            "cpu_total_s": sum(cpu), "projected_wall_s": total / CORES_PROJECTED,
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
              f"{e['dask2_wall_s']:.1f} s (start {e['dask2_start_s']:.1f} s)")
        print(f"  Dask's overhead per task {e['overhead_per_task_s'] * 1e3:.0f} ms "
              f"({e['overhead_pct']:.1f} % of a task, inside the 1-worker run); a worker's "
              f"first task {e['dask1_first_task_s']:.2f} s against the median "
              f"{e['dask1_task_wall_median_s']:.2f} s; 2 workers x "
              f"{e['speedup_2_over_1']:.2f} over 1")
    if args.results is not None:
        overhead = figures.get("engine", {}).get("overhead_per_task_s", 0.0)
        pr = projection(args.results, max(overhead, 0.0))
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
