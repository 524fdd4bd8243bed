"""Time per solver step of a scenario (default S2, two-axis machines with IEEE exciters).

Usage: .venv/bin/python scripts/time_steps.py [scenario] [exciter_input] [t_end]
Prints the median / mean / p95 wall time of `Simulator.advance` (one dt_control, here one
step h), the thread's CPU time per step, and the solver counters. A quick check, not the
ANDES comparison benchmark.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from spm_sim.scenario import load_scenario
from spm_sim.simulator import Simulator


def main(argv: list[str]) -> None:
    name = argv[1] if len(argv) > 1 else "s2_fault_bus1"
    exciter_input = argv[2] if len(argv) > 2 else "avr_summing"
    changes = {"exciter_input": exciter_input}
    if len(argv) > 3:
        changes["t_end"] = float(argv[3])
    sc = load_scenario(name).with_(**changes)
    t0 = time.perf_counter()
    sim = Simulator(sc)
    t_init = time.perf_counter() - t0
    u = np.zeros(sim.m)
    times, cpu = [], []
    while not sim.done:
        t, c = time.perf_counter(), time.thread_time()
        sim.advance(u)
        times.append(time.perf_counter() - t)
        cpu.append(time.thread_time() - c)
    ms = np.array(times) * 1e3 / sc.substeps
    cpu_ms = np.array(cpu) * 1e3 / sc.substeps
    print(f"{name} ({sc.machine_model}, exciter_input={exciter_input}, h={sc.h} s, "
          f"{sim.m} machines, {sim.model.nx} states, {sim.model.ny} algebraic)")
    print(f"init {t_init * 1e3:.1f} ms; per step: median {np.median(ms):.3f} ms, mean "
          f"{ms.mean():.3f} ms, p95 {np.percentile(ms, 95):.3f} ms, max {ms.max():.2f} ms; "
          f"total {ms.sum() / 1e3:.2f} s for {len(ms)} steps")
    print(f"CPU time of this thread per step (insensitive to other load on the machine): "
          f"median {np.median(cpu_ms):.3f} ms, mean {cpu_ms.mean():.3f} ms")
    st = sim.solver.stats
    print(f"solver: {st.iterations / st.steps:.2f} Newton iterations/step, "
          f"{st.factorizations} factorizations, {st.algebraic_solves} algebraic re-solves")


if __name__ == "__main__":
    main(sys.argv)
