#!/usr/bin/env python3
"""Benchmark of the grid simulator (spm_sim) against ANDES on the same case size.

Usage (from the product's venv):
    .venv/bin/python scripts/bench_simulator.py                 # h = 10 ms and 5 ms, 20 s
    .venv/bin/python scripts/bench_simulator.py --h 0.01 --t-end 5 --skip-andes
Options: --scenario (default config/scenarios/s2_fault_bus1.yaml), --h (one or more steps, s),
--t-end (simulated s), --skip-andes, --repeat N (best of N by median, for shared cores),
--exciter-input (override the scenario's mode).

Product: scenario S2 (three-phase fault at bus 1 at 0.2 s, cleared 0.25 s later), the
scenario's 54 two-axis machines with their exciters (AC4C on generators, DC1C on condensers),
controllers off (u = 0: this measures the simulator only), dt_control = h, so each
``Simulator.advance`` is one trapezoid step. Per-step figures are the wall time of each
advance() call; import and setup (power flow, initialization) are printed separately.

ANDES 2.0.0 (GPL-3, separate venv, subprocess: scripts/andes_env.py, scripts/andes_oracle.py):
the same case118 data, 54 GENROU with the product's d/q-axis data (sub-transient data assumed,
see andes_env.GENROU_SUBTRANSIENT), IEEEX1 (DC1 type) on condensers and EXAC4 (AC4 type) on
generators with the product's exciter data (and the K_E the product computed for its
self-excited DC1C units; ANDES's T_R >= 0.01 s), constant-impedance loads, the same fault and h;
ANDES's own TDS defaults otherwise (implicit trapezoid, tol 1e-4, lazy Jacobian), fixed step
(fixt = 1, shrinkt = 0, step pinned to h) and its usual extra steps at t_e -/+ 1e-4 s around
events. Per-step figures: call-to-call wall time of TDS.itm_step (one whole loop iteration),
the t = 0 step excluded. Code generation (~/.andes, once) and import/setup are printed
separately, excluded from the per-step figures.

The target for the product is a median of at most 1.5 ms per step at h = 10 ms; ANDES runs
the same case side by side in the same call. The script prints figures; it asserts nothing.
Run it briefly: it uses one core for well under a minute per step size.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIO = REPO / "config" / "scenarios" / "s2_fault_bus1.yaml"
TARGET_MS = 1.5


def _load_andes_env() -> Any:
    spec = importlib.util.spec_from_file_location("andes_env", REPO / "scripts" / "andes_env.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def step_stats(walls: np.ndarray) -> dict[str, float]:
    if len(walls) == 0:
        return {"median_ms": float("nan"), "p99_ms": float("nan"), "mean_ms": float("nan"),
                "max_ms": float("nan")}
    ms = 1e3 * np.asarray(walls)
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
            "mean_ms": float(ms.mean()), "max_ms": float(ms.max())}


def bench_product(scenario: Any, h: float, t_end: float, exciter_input: str | None
                  ) -> dict[str, Any]:
    from spm_sim.simulator import SimulationDiverged, Simulator

    changes: dict[str, Any] = {"h": h, "dt_control": h, "t_end": t_end,
                               "controllers": {"default": "none"}}
    if exciter_input:
        changes["exciter_input"] = exciter_input
    sc = scenario.with_(**changes)
    t0 = time.perf_counter()
    sim = Simulator(sc)
    setup = time.perf_counter() - t0
    walls, cpus = [], []
    failure = ""
    t_run = time.perf_counter()
    try:
        while not sim.done:
            a, c = time.perf_counter(), time.thread_time()
            sim.advance()
            walls.append(time.perf_counter() - a)
            cpus.append(time.thread_time() - c)
    except SimulationDiverged as exc:
        failure = str(exc)
    run = time.perf_counter() - t_run
    return {"setup_s": setup, "run_s": run, "steps": len(walls), "t_reached": sim.t,
            "failure": failure, "stats": step_stats(np.array(walls)),
            "cpu": step_stats(np.array(cpus)), "sim": sim, "scenario": sc,
            "solver_stats": sim.solver.stats}


def bench_andes(andes_env: Any, sim: Any, scenario: Any, h: float, t_end: float,
                workdir: Path) -> dict[str, Any]:
    spec = andes_env.genrou_spec(sim.case, sim.dyn, scenario.events, h, t_end,
                                 ke=andes_env.effective_ke(sim),
                                 load_model=scenario.load_model)
    out = andes_env.run_oracle(spec, workdir)
    walls = np.asarray(out["step_wall"], dtype=float)
    n_exc = {m: sum(1 for e in spec["exciters"] if e["model"] == m) for m in ("IEEEX1", "EXAC4")}
    return {
        "process_s": float(out["process_wall"]), "import_s": float(out["timing_import"]),
        "build_s": float(out["timing_build"]), "pflow_s": float(out["timing_pflow"]),
        "tds_init_s": float(out["timing_tds_init"]), "run_s": float(out["timing_tds_run"]),
        "steps": len(walls), "converged": bool(out["converged"]),
        "t_reached": float(out["t"][-1]) if len(out["t"]) else 0.0,
        "stats": step_stats(walls), "exciters": n_exc,
        "cpu": step_stats(np.asarray(out["step_cpu"], dtype=float)),
        "newton_iterations": int(np.sum(out["step_niter"])),
    }


def _fmt_stats(s: dict[str, float]) -> str:
    return (f"median {s['median_ms']:.3f} ms, p99 {s['p99_ms']:.3f} ms, "
            f"mean {s['mean_ms']:.3f} ms, max {s['max_ms']:.3f} ms")


def main() -> int:
    logging.basicConfig(level=logging.WARNING)
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
    parser.add_argument("--h", type=float, nargs="+", action="extend", default=None,
                        help="integration step(s), s; repeated, they add up "
                             "(default: 0.01 0.005)")
    parser.add_argument("--t-end", type=float, default=20.0, help="simulated time, s")
    parser.add_argument("--skip-andes", action="store_true", help="product only")
    parser.add_argument("--repeat", type=int, default=1,
                        help="runs per tool and h; the run with the lowest median is shown "
                             "(the others' medians are listed: the cores are shared)")
    parser.add_argument("--exciter-input", choices=("avr_summing", "direct_efd", "none"),
                        default=None, help="override the scenario's exciter_input")
    parser.add_argument("--json", type=Path, default=None,
                        help="also write the summary's figures to this file")
    args = parser.parse_args()
    args.h = args.h or [0.01, 0.005]

    sys.path.insert(0, str(REPO))
    t0 = time.perf_counter()
    from spm_sim.scenario import load_scenario
    from spm_sim.simulator import Simulator  # noqa: F401  (import cost measured here)

    import_s = time.perf_counter() - t0
    scenario = load_scenario(args.scenario)
    print(f"scenario {scenario.name} ({args.scenario}), t_end {args.t_end} s, "
          f"machine_model {scenario.machine_model}, "
          f"exciter_input {args.exciter_input or scenario.exciter_input}, controllers off")
    print(f"events: {', '.join(e.describe() for e in scenario.events)}")
    print(f"product: import spm_sim {import_s * 1e3:.0f} ms (excluded)")

    andes_env = None
    if not args.skip_andes:
        andes_env = _load_andes_env()
        pycode = Path.home() / ".andes" / "pycode"
        fresh = not pycode.exists()
        try:
            t_env = time.perf_counter()
            andes_env.ensure_andes_env()
            env_s = time.perf_counter() - t_env
            prep_s = andes_env.prepare_oracle()
        except andes_env.AndesEnvError as exc:
            print(f"ANDES unavailable, skipped: {exc}")
            andes_env = None
        else:
            what = "code generation into ~/.andes" if fresh else "code already generated; check"
            print(f"ANDES: venv ready in {env_s:.1f} s; {what}: {prep_s:.1f} s "
                  f"(subprocess incl. import; excluded)")

    rows = []
    for h in args.h:
        print(f"\n== h = {h * 1e3:g} ms, {args.t_end:g} s simulated ==")
        prods = [bench_product(scenario, h, args.t_end, args.exciter_input)
                 for _ in range(max(1, args.repeat))]
        prod = min(prods, key=lambda r: r["stats"]["median_ms"])
        if len(prods) > 1:
            medians = ", ".join(f"{r['stats']['median_ms']:.3f}" for r in prods)
            print(f"product  medians of {len(prods)} runs (ms): {medians}; best shown")
        st = prod["solver_stats"]
        print(f"product  setup {prod['setup_s'] * 1e3:.0f} ms (power flow + init, excluded); "
              f"{prod['steps']} steps in {prod['run_s']:.2f} s; {_fmt_stats(prod['stats'])}")
        print(f"         thread CPU per step: {_fmt_stats(prod['cpu'])}")
        print(f"         solver: {st.steps} steps, {st.iterations} Newton iterations, "
              f"{st.factorizations} LU factorizations, {st.algebraic_solves} algebraic solves")
        if prod["failure"]:
            print(f"         FAILED at t = {prod['t_reached']:.3f} s: {prod['failure']}")
        andes = None
        if andes_env is not None:
            runs = []
            for _ in range(max(1, args.repeat)):
                with tempfile.TemporaryDirectory(prefix="bench-andes-") as tmp:
                    runs.append(bench_andes(andes_env, prod["sim"], prod["scenario"], h,
                                            args.t_end, Path(tmp)))
            andes = min(runs, key=lambda r: r["stats"]["median_ms"])
            if len(runs) > 1:
                medians = ", ".join(f"{r['stats']['median_ms']:.3f}" for r in runs)
                print(f"ANDES    medians of {len(runs)} runs (ms): {medians}; best shown")
            print(f"ANDES    process {andes['process_s']:.2f} s = import "
                  f"{andes['import_s']:.2f} s + build {andes['build_s']:.2f} s + pflow "
                  f"{andes['pflow_s']:.3f} s + TDS init {andes['tds_init_s']:.3f} s (excluded) "
                  f"+ TDS run {andes['run_s']:.2f} s (+ interpreter start, npz)")
            print(f"         {andes['steps']} steps (incl. its t_e -/+ 1e-4 s event steps), "
                  f"converged {andes['converged']}, t reached {andes['t_reached']:.3f} s; "
                  f"{_fmt_stats(andes['stats'])}")
            print(f"         thread CPU per step: {_fmt_stats(andes['cpu'])}")
            print(f"         {andes['newton_iterations']} Newton iterations; "
                  f"exciters {andes['exciters']}")
            ratio = andes["stats"]["median_ms"] / prod["stats"]["median_ms"]
            ratio_cpu = andes["cpu"]["median_ms"] / prod["cpu"]["median_ms"]
            print(f"ratio    ANDES / product median per step: wall {ratio:.2f}, CPU "
                  f"{ratio_cpu:.2f}; run wall {andes['run_s'] / prod['run_s']:.2f}")
        rows.append((h, prod, andes))

    print("\n== summary: wall ms per step, median / p99 (CPU median) ==")
    print(f"{'h ms':>6} {'product':>26} {'ANDES':>26} {'ratio':>7}  product target")
    for h, prod, andes in rows:
        p = prod["stats"]
        a = andes["stats"] if andes else None
        a_txt = (f"{a['median_ms']:.3f} / {a['p99_ms']:.3f} "
                 f"({andes['cpu']['median_ms']:.3f})") if a else "skipped"
        p_txt = f"{p['median_ms']:.3f} / {p['p99_ms']:.3f} ({prod['cpu']['median_ms']:.3f})"
        r_txt = f"{a['median_ms'] / p['median_ms']:.2f}" if a else "-"
        target = ""
        if abs(h - 0.01) < 1e-12:
            ok = p["median_ms"] <= TARGET_MS and not prod["failure"]
            target = f"<= {TARGET_MS} ms median: {'met' if ok else 'NOT met'}"
        fail = " (product FAILED)" if prod["failure"] else ""
        print(f"{h * 1e3:>6g} {p_txt:>26} {a_txt:>26} {r_txt:>7}  {target}{fail}")
    if args.json:
        args.json.write_text(json.dumps([
            {"h": h, "t_end": args.t_end, "failure": prod["failure"],
             "product_ms": prod["stats"]["median_ms"], "product_cpu_ms": prod["cpu"]["median_ms"],
             "andes_ms": andes["stats"]["median_ms"] if andes else None,
             "andes_cpu_ms": andes["cpu"]["median_ms"] if andes else None}
            for h, prod, andes in rows], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
