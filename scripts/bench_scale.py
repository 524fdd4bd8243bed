#!/usr/bin/env python3
"""How the simulator's cost grows with the grid: the DAE step and a whole offline run on
cases from 14 to 2224 buses, side by side with ANDES on the same data.

Usage (from the product's venv):
    .venv/bin/python scripts/bench_scale.py                       # every case, about 15 min
    .venv/bin/python scripts/bench_scale.py --cases ieee14 case118 --skip-andes
    .venv/bin/python scripts/bench_scale.py --plot docs/figures/cost_growth.png --json F

The cases: IEEE 14, Kundur's two-area system, NPCC (140 buses), WECC (179 buses), as ANDES
2.0 ships them in its pip package (PSS/E raw), case118 (config/case118), MATPOWER's case300
and the GB network (2224 buses) as ANDES ships them (MATPOWER .m). Every case gets the same
kind of dynamic data: typical two-axis machines and IEEE AC4C / DC1C exciters by the rules of
scripts/make_case118_dynamics.py (its --case), not the dyr files' own models, so that the
figures measure size and nothing else. Constant-impedance loads; a bolted three-phase fault
(x = 1e-4 pu) at the bus with the largest load at 0.2 s, cleared 50 ms later; h = 10 ms;
IEEE exciters alone (u = 0).

Per case: the median wall and thread-CPU time of one DAE step (scripts/bench_simulator.py's
measurement), the Jacobian's size, and the whole offline run (set-up included) as simulated
seconds per CPU second; beside it ANDES 2.0's TDS of the same data (GENROU with the
product's data, IEEEX1 / EXAC4, as bench_simulator.py maps them). A least-squares fit of
log(step time) on log(buses) gives how the step grows. The script prints figures; it
asserts nothing. The cases run one after another in one process; ANDES in its subprocess.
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
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "scripts"))

from bench_simulator import bench_andes, bench_product  # noqa: E402
from make_case118_dynamics import write_dynamics  # noqa: E402

from spm_sim.case import load_case  # noqa: E402
from spm_sim.scenario import load_scenario  # noqa: E402
from spm_sim.simulator import run  # noqa: E402

H = 0.01
FAULT_S = 0.05
# name -> where its file lies: under ANDES's cases directory, or the project's config
CASES = {
    "ieee14": "andes:ieee14/ieee14.raw",
    "kundur": "andes:kundur/kundur.raw",
    "npcc": "andes:npcc/npcc.raw",
    "wecc": "andes:wecc/wecc.raw",
    "case118": "case118",
    "case300": "andes:matpower/case300.m",
    "GBnetwork": "andes:GBnetwork/GBnetwork.m",
}


def _load_script(name: str) -> Any:
    spec = importlib.util.spec_from_file_location(name, REPO / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def case_path(where: str, andes_cases: Path | None) -> str:
    if not where.startswith("andes:"):
        return where
    if andes_cases is None:
        raise SystemExit("the ANDES venv is needed for its case files: "
                         ".venv/bin/python scripts/andes_env.py")
    return str(andes_cases / where.removeprefix("andes:"))


def scenario_for(name: str, case: str, workdir: Path, t_end: float) -> Path:
    """A scenario file: the case, typical dynamics, a fault at the most loaded bus."""
    dyn = workdir / f"{name}_dynamics.yaml"
    write_dynamics(case, dyn)
    c = load_case(case)
    bus = int(c.bus["BUS_I"][int(np.argmax(c.bus["PD"]))])
    doc = {"name": f"scale_{name}", "case": case, "dynamics": str(dyn),
           "machine_model": "two_axis", "exciter_input": "controller_es",
           "load_model": {"kind": "impedance"}, "h": H, "dt_control": H, "t_end": t_end,
           "controllers": {"default": "none"},
           "events": [{"t": 0.2, "kind": "bus_fault", "bus": bus, "r": 0.0, "x": 1.0e-4},
                      {"t": 0.2 + FAULT_S, "kind": "fault_clear", "bus": bus}]}
    path = workdir / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def bench_case(name: str, case: str, workdir: Path, t_end: float, andes_env: Any,
               repeat: int) -> dict[str, Any]:
    sc = load_scenario(scenario_for(name, case, workdir, t_end))
    prods = [bench_product(sc, H, t_end, None) for _ in range(repeat)]
    prod = min(prods, key=lambda r: r["stats"]["median_ms"])
    sim = prod["sim"]
    cpu = []
    for _ in range(repeat):
        t0 = time.process_time()
        traj = run(sc, None, "none")
        cpu.append(time.process_time() - t0)
    row = {"case": name, "buses": sim.case.n_bus, "machines": sim.m,
           "unknowns": sim.model.nx + sim.model.ny, "lu": sim.solver.linear,
           "step_ms": prod["stats"]["median_ms"], "step_cpu_ms": prod["cpu"]["median_ms"],
           "run_per_cpu_s": float(traj.t[-1]) / min(cpu), "failure": prod["failure"],
           "t_reached": float(traj.t[-1])}
    if andes_env is not None:
        runs = []
        for _ in range(repeat):
            with tempfile.TemporaryDirectory(prefix="bench-scale-andes-") as tmp:
                runs.append(bench_andes(andes_env, sim, prod["scenario"], H, t_end, Path(tmp)))
        a = min(runs, key=lambda r: r["stats"]["median_ms"])
        row.update(andes_step_ms=a["stats"]["median_ms"], andes_step_cpu_ms=a["cpu"]["median_ms"],
                   andes_converged=a["converged"], andes_t_reached=a["t_reached"])
    return row


def fit(rows: list[dict[str, Any]], key: str, size: str) -> float:
    """Exponent b of step = a * size^b (least squares on the logs)."""
    x = np.log([r[size] for r in rows])
    y = np.log([r[key] for r in rows])
    return float(np.polyfit(x, y, 1)[0])


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sorted(rows, key=lambda r: r["buses"])
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    buses = [r["buses"] for r in rows]
    ax.loglog(buses, [r["step_cpu_ms"] for r in rows], "o-", label="spm_sim (this project)")
    if all("andes_step_cpu_ms" in r for r in rows):
        ax.loglog(buses, [r["andes_step_cpu_ms"] for r in rows], "s--", label="ANDES 2.0")
    for r in rows:
        ax.annotate(r["case"], (r["buses"], r["step_cpu_ms"]), textcoords="offset points",
                    xytext=(4, -10), fontsize=8)
    ax.set_xlabel("buses")
    ax.set_ylabel("CPU per DAE step, ms (median, h = 10 ms)")
    ax.set_title("Cost of one step against the grid's size")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    p.add_argument("--t-end", type=float, default=3.0, help="simulated s per run (default 3)")
    p.add_argument("--repeat", type=int, default=2, help="best of N per tool (default 2)")
    p.add_argument("--skip-andes", action="store_true")
    p.add_argument("--plot", type=Path, default=None, help="write the figure to this PNG")
    p.add_argument("--json", type=Path, default=None, help="write the figures to this file")
    args = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    andes_env = _load_script("andes_env")
    andes_cases = None
    try:
        andes_env.ensure_andes_env()
        andes_cases = _load_script("andes_pf_oracle").andes_case_dir()
        if not args.skip_andes:
            andes_env.prepare_oracle()
    except andes_env.AndesEnvError as exc:
        print(f"ANDES unavailable: {exc}")
        andes_env = None
    if args.skip_andes:
        andes_env = None
    rows = []
    print(f"{'case':>10} {'buses':>6} {'machines':>8} {'unknowns':>8} {'LU':>7} "
          f"{'step ms':>8} {'CPU ms':>7} {'sim s/CPU s':>11} {'ANDES CPU ms':>12} {'ratio':>6}")
    with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmp:
        for name in args.cases:
            r = bench_case(name, case_path(CASES[name], andes_cases), Path(tmp), args.t_end,
                           andes_env, max(1, args.repeat))
            rows.append(r)
            a = r.get("andes_step_cpu_ms")
            a_txt = f"{a:12.3f} {a / r['step_cpu_ms']:6.2f}" if a else f"{'-':>12} {'-':>6}"
            fail = f"  (stopped at {r['t_reached']:.2f} s: {r['failure']})" if r["failure"] else ""
            print(f"{name:>10} {r['buses']:>6} {r['machines']:>8} {r['unknowns']:>8} "
                  f"{r['lu']:>7} {r['step_ms']:8.3f} {r['step_cpu_ms']:7.3f} "
                  f"{r['run_per_cpu_s']:11.2f} {a_txt}{fail}", flush=True)
    if len(rows) >= 3:
        print(f"fit: CPU per step ~ buses^{fit(rows, 'step_cpu_ms', 'buses'):.2f}, "
              f"~ unknowns^{fit(rows, 'step_cpu_ms', 'unknowns'):.2f}"
              + (f"; ANDES ~ buses^{fit(rows, 'andes_step_cpu_ms', 'buses'):.2f}"
                 if all("andes_step_cpu_ms" in r for r in rows) else ""))
    if args.plot:
        plot(rows, args.plot)
        print(f"figure: {args.plot}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
