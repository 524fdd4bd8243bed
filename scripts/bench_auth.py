#!/usr/bin/env python3
"""Benchmark: what the measurement tags cost per lockstep step for 54 machines, beside untagged
samples, in the same run.

One step's 54 samples of S2 (spm_sim.simulator.Simulator at its operating point), made and
read the way the runtime does it, each path timed tagged and untagged, interleaved (every
repetition times every path once, so a change in the machine's load hits all alike):

- simulator, per step: the 54 CDR images (spm_runtime.wire.MeasurementEncoder.encode: a
  fixed layout per machine, the tag computed per machine) against the same images with an
  all-zero tag (encode_untagged, the bytes of the layout before the tags but 32 zero bytes);
- controllers, per step (54 of them, summed): decode each image
  (spm_runtime.wire.MeasurementDecoder) and check it (spm_runtime.sample_gate.SampleGate:
  run id, tag) against decoding it only;
- for scale, the commands' tags the same way (spm_runtime.wire.CommandEncoder.encode with its
  tag, and the simulator's check spm_runtime.auth.CommandSigner.valid), against the same
  layout with an all-zero tag and no check.

Printed: the median µs per step of each path, tagged and untagged side by side, and the
difference: the tags' cost per step and per machine (a command is tagged by its controller and
checked by the simulator: two tags per machine). The CPU time of this thread, each figure the
mean over --steps steps, the median over --repeat repetitions.

    .venv/bin/python scripts/bench_auth.py [--steps 2000] [--repeat 7]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from collections.abc import Callable

from spm_runtime.auth import RunKeys
from spm_runtime.sample_gate import SampleGate
from spm_runtime.wire import CommandEncoder, MeasurementDecoder, MeasurementEncoder, quantity_rows
from spm_sim.interface import MachineId, stamp_parts
from spm_sim.scenario import load_scenario
from spm_sim.simulator import Simulator

SCENARIO = "s2_fault_bus1"


def per_step_us(work: Callable[[int], None], steps: int) -> float:
    """Mean CPU µs of work(step) over steps steps (thread CPU clock, ns)."""
    start = time.thread_time_ns()
    for k in range(steps):
        work(k)
    return (time.thread_time_ns() - start) / steps / 1e3


def paths(steps: int) -> dict[str, tuple[Callable[[int], None], Callable[[int], None]]]:
    """name -> (tagged, untagged) work of one step."""
    sim = Simulator(load_scenario(SCENARIO))
    base = sim.measurements()
    keys = RunKeys.fresh()
    encoder = MeasurementEncoder(sim.machine_buses, keys)
    machines = MachineId.all(len(sim.machine_buses))
    samples = [dataclasses.replace(base, step=k, t=k * 0.01) for k in range(steps)]
    images = [encoder.encode(s) for s in samples]
    decoders = [MeasurementDecoder() for _ in machines]
    gates = [SampleGate(keys.signer(m), m) for m in machines]
    cmd_encoders = [CommandEncoder(m, "aec", f"/{m.name}/controller", keys.signer(m))
                    for m in machines]
    signers = [keys.signer(m) for m in machines]
    zero_tag = bytes(32)

    def sim_tagged(k: int) -> None:
        encoder.encode(samples[k])

    def sim_untagged(k: int) -> None:
        encoder.encode_untagged(samples[k], quantity_rows(samples[k]))

    def ctrl_tagged(k: int) -> None:
        for data, decoder, gate in zip(images[k], decoders, gates, strict=True):
            if gate.refusal(decoder.decode(data), k - 1) is not None:
                raise AssertionError("a genuine sample refused")

    def ctrl_untagged(k: int) -> None:
        for data, decoder in zip(images[k], decoders, strict=True):
            decoder.decode(data)

    def cmd_tagged(k: int) -> None:
        sec, nanosec = stamp_parts(k * 0.01)
        for m, enc, signer in zip(machines, cmd_encoders, signers, strict=True):
            enc.encode(sec=sec, nanosec=nanosec, step=k, u=0.01, status=0, rejected_inputs=0)
            if not signer.valid(m, k, 0.01, 0, signer.tag(m, k, 0.01, 0)):
                raise AssertionError("a genuine command refused")

    def cmd_untagged(k: int) -> None:
        sec, nanosec = stamp_parts(k * 0.01)
        for enc in cmd_encoders:
            enc.layout.encode(*enc._in_slot_order((sec, nanosec, k, 0.01, 0, 0, zero_tag)))

    return {"simulator: 54 sample images": (sim_tagged, sim_untagged),
            "controllers: 54 samples read": (ctrl_tagged, ctrl_untagged),
            "commands: 54 made and checked": (cmd_tagged, cmd_untagged)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000, help="steps per timing")
    parser.add_argument("--repeat", type=int, default=7, help="interleaved repetitions")
    args = parser.parse_args()
    if args.steps < 1 or args.repeat < 1:
        parser.error("--steps and --repeat must be >= 1")
    work = paths(args.steps)
    figures: dict[tuple[str, str], list[float]] = {}
    for rep in range(args.repeat):
        for name, (tagged, untagged) in work.items():
            order = (("tagged", tagged), ("untagged", untagged))
            for label, fn in order if rep % 2 == 0 else order[::-1]:
                figures.setdefault((name, label), []).append(per_step_us(fn, args.steps))
    print(f"{SCENARIO}, 54 machines, {args.steps} steps x {args.repeat} repetitions "
          "(median CPU µs per step)")
    print(f"{'path':<32}{'tagged':>10}{'untagged':>10}{'tags':>10}{'per machine':>12}")
    for name in work:
        tagged = statistics.median(figures[(name, "tagged")])
        untagged = statistics.median(figures[(name, "untagged")])
        print(f"{name:<32}{tagged:>10.1f}{untagged:>10.1f}{tagged - untagged:>10.1f}"
              f"{(tagged - untagged) / 54:>12.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
