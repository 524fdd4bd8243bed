#!/usr/bin/env python3
"""Cost of one controller step per E'_q source: plant, algebraic, EKF, side by side.

Records the 54 machines' published measurements of a scenario once (in-process loop, the
scenario's sensors plus `--noise` standard noise), then replays each machine's own stream
through a fresh source / AEC controller per kind and prints µs per update (best of --repeat
passes; the machine is shared, so only the side-by-side ratio is meaningful) and the cost of
the 54 updates of one 10 ms step.

    .venv/bin/python scripts/bench_estimators.py [s2_fault_bus1] [--t-end 1.0] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from aec_node.base import LocalMachineParams, make_eq_prime_source
from aec_node.closed_loop import ControllerBank
from aec_node.controllers import local_machine_params, make_controller
from aec_node.settings import settings_from_dict
from spm_sim.interface import MachineId
from spm_sim.measurement import LocalMeasurement, MeasurementSet
from spm_sim.scenario import load_scenario
from spm_sim.simulator import run

KINDS = ("plant", "algebraic", "ekf")


def record_streams(scenario: str, t_end: float, noise: bool
                   ) -> tuple[list[list[LocalMeasurement]], list[LocalMachineParams], float]:
    """Every machine's published samples over a closed-loop run (AEC with the default
    settings, the project's loop), to replay into the sources and controllers timed."""
    sc = load_scenario(scenario).with_horizon(t_end)
    if noise:
        sc = sc.with_(measurement={"seed": 1, "noise": "standard"})
    sc = sc.with_(controllers={"default": "aec"})
    bank = ControllerBank.build(sc)
    machines = MachineId.all(len(bank.controllers))
    streams: list[list[LocalMeasurement]] = [[] for _ in machines]

    def recorded(meas: MeasurementSet) -> np.ndarray:
        published = bank.sensors.apply(meas).measurements  # a pure function of seed and step
        for j, stream in enumerate(streams):
            stream.append(published.local(j))
        return bank(meas)

    run(sc, recorded)
    return streams, [local_machine_params(sc, m) for m in machines], sc.dt_control


def time_per_update(make, streams, repeat: int) -> float:
    """Best of `repeat` passes over every machine's stream, µs per update."""
    n = sum(len(s) for s in streams)
    best = float("inf")
    for _ in range(repeat):
        objects = [make(j) for j in range(len(streams))]
        t0 = time.perf_counter()
        for obj, stream in zip(objects, streams, strict=True):
            for m in stream:
                obj(m)
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="s2_fault_bus1")
    ap.add_argument("--t-end", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-noise", action="store_true", help="the scenario's own sensors only")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    streams, params, dt = record_streams(args.scenario, args.t_end, not args.no_noise)
    m, n = len(streams), len(streams[0])
    print(f"{args.scenario}: {m} machines x {n} samples "
          f"({'standard noise' if not args.no_noise else 'scenario sensors'}), best of "
          f"{args.repeat}")
    print(f"{'kind':10s} {'source µs/update':>17s} {'AEC step µs/update':>19s} "
          f"{'54 AEC updates ms/step':>23s}")
    figures: dict[str, dict[str, float]] = {}
    for kind in KINDS:
        settings = settings_from_dict({"estimator": {"kind": kind}})

        def source(j, settings=settings):
            return make_eq_prime_source(settings, params[j]).estimate

        def controller(j, settings=settings):
            return make_controller("aec", params[j], settings, dt).update

        t_source = time_per_update(source, streams, args.repeat)
        t_ctrl = time_per_update(controller, streams, args.repeat)
        print(f"{kind:10s} {t_source:17.1f} {t_ctrl:19.1f} {t_ctrl * m / 1e3:23.2f}")
        figures[kind] = {"source_us": t_source, "aec_update_us": t_ctrl}
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
