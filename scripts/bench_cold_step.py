#!/usr/bin/env python3
"""Benchmark: one controller-step's Python, with warm caches and with the caches evicted.

In a launched run each of the 54 controller processes runs once per step, after the simulator
and the 53 others have run on the same 2 cores: its code objects and data come from memory,
not from the CPU's caches, and each part of its step costs several times what it costs in a
loop that runs nothing else (docs/design.md, "Cold caches"). Here one controller node (real
rclpy, one DDS participant, publishing to no subscriber) answers S2's machine-1 samples step
after step, each part timed by its thread CPU (time.thread_time_ns), median per part:
``warm`` with nothing between the steps, ``cold`` with a buffer of ``--evict-mb`` MB written
between them (64 MB: more than this machine's last-level cache).

Parts: decoding the sample, the controller's update (guard, E'_q source, control law), the
command's bytes (encode + tag), publish, the status (its share per step: every 10th step),
the whole ``on_bytes`` (another series of steps; not the sum: each part is also timed by
itself, its timer included), and a pass of the wait-set loop (spm_runtime.spin.TakeLoop:
wait, take, on_bytes; a third series, each sample published by another node of the process
and delivered before the pass; the launched controllers' loop until they answered from the
DDS thread, `--controller-loop waitset` now). ``timer`` is an empty part: what
a pair of readings costs.

With ``--previous DIR`` (a source tree of another commit, e.g. ``git archive REV | tar -x -C
DIR``) each repetition measures both trees, alternating, each in its own process.

    .venv/bin/python scripts/bench_cold_step.py [--steps 2000] [--evict-mb 64] [--repeat 3]
        [--previous DIR]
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

ROOT = Path(__file__).resolve().parent.parent
DELIVERY_S = 0.0005  # after a publish, before the pass: the sample is in the reader
PARTS = ("timer", "decode", "update", "command bytes", "publish", "status", "on_bytes",
         "loop pass")


def measure(steps: int, evict_mb: int) -> dict[str, dict[str, float]]:
    """In this process (the tree on sys.path): median µs per part, warm and cold."""
    import dataclasses
    import time

    import numpy as np
    import rclpy
    from rclpy.parameter import Parameter
    from spm_msgs.msg import MachineMeasurement

    from spm_runtime.auth import RunKeys, write_key_file
    from spm_runtime.controller_node import ControllerNode
    from spm_runtime.dds import free_domain_id, ros_environment
    from spm_runtime.qos import lockstep_profiles
    from spm_runtime.spin import TakeLoop
    from spm_runtime.wire import MeasurementEncoder, OutgoingSample, stamp_parts
    from spm_sim.interface import MachineId
    from spm_sim.scenario import load_scenario
    from spm_sim.simulator import Simulator

    os.environ.update(ros_environment(free_domain_id(), many_participants=False))
    keys = RunKeys.fresh()
    key_file = Path(tempfile.mkdtemp()) / "run.key"
    write_key_file(str(key_file), keys)
    rclpy.init()
    node = ControllerNode(lean=True, namespace=MachineId(1).namespace, parameter_overrides=[
        Parameter("machine_index", value=1), Parameter("auth.key_file", value=str(key_file))])
    sim = Simulator(load_scenario("s2_fault_bus1"))
    encoder = MeasurementEncoder(sim.machine_buses, keys.run_id)
    first = sim.measurements()
    samples = [OutgoingSample(encoder, dataclasses.replace(first, step=k, t=0.01 * k))[0]
               for k in range(6 * steps + 1)]
    sender = rclpy.create_node("bench_cold_step_sender")
    measurement_pub = sender.create_publisher(
        MachineMeasurement, MachineId(1).measurement_topic, lockstep_profiles(False)[0])
    loop = TakeLoop()
    loop.add_node(node)
    while measurement_pub.get_subscription_count() == 0:
        time.sleep(0.01)
    measurement_pub.publish(samples[0])  # step 0: the equilibrium
    while not loop.spin_once(timeout_sec=1.0):
        pass
    clock = time.thread_time_ns
    buffer = np.zeros(evict_mb * 1024 * 1024 // 8)

    def evict() -> None:
        np.add(buffer, 1.0, out=buffer)
    publisher = node.command_route.publisher

    def one_step(data: bytes, out: dict[str, list[int]]) -> None:
        t0 = clock()
        t1 = clock()
        m, run_id = node.decoder.decode(data)
        t2 = clock()
        node._is_mine(m, run_id)
        u, status = node.controller.update(m)
        t3 = clock()
        sec, nanosec = stamp_parts(m.t)
        image = node.encoder.encode(sec=sec, nanosec=nanosec, step=m.step, u=u, status=status,
                                    rejected_inputs=node.controller.rejected_inputs)
        t4 = clock()
        publisher.publish(image)
        t5 = clock()
        node._maybe_status(m)
        t6 = clock()
        for part, ns in zip(PARTS, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5),
                            strict=False):
            out[part].append(ns)

    def whole(data: bytes, out: dict[str, list[int]]) -> None:
        t0 = clock()
        node.on_bytes(data)
        out["on_bytes"].append(clock() - t0)

    def loop_pass(data: bytes, out: dict[str, list[int]]) -> None:
        measurement_pub.publish(data)
        time.sleep(DELIVERY_S)
        if evicting:
            evict()
        t0 = clock()
        loop.spin_once(timeout_sec=1.0)
        out["loop pass"].append(clock() - t0)

    result = {}
    batches = iter(range(6))
    for label, evicting in (("warm", False), ("cold", True)):
        out: dict[str, list[int]] = {part: [] for part in PARTS}
        for step_fn in (one_step, whole, loop_pass):
            start = 1 + next(batches) * steps
            for data in samples[start:start + steps]:
                if evicting and step_fn is not loop_pass:  # (it evicts after publishing)
                    evict()
                step_fn(data, out)
        # the status runs every 10th step: its share per step is its mean
        result[label] = {part: (statistics.fmean(v) if part == "status" else
                                statistics.median(v)) / 1e3 for part, v in out.items()}
    node.destroy_node()
    sender.destroy_node()
    rclpy.shutdown()
    return result


def run_tree(tree: Path, steps: int, evict_mb: int) -> dict[str, dict[str, float]]:
    """measure() in a child process with tree's sources first on sys.path."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(tree), *filter(None, [os.environ.get("PYTHONPATH")])]))
    out = subprocess.run([sys.executable, __file__, "--worker", "--steps", str(steps),
                          "--evict-mb", str(evict_mb)], env=env, cwd=tree, check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=2000, help="steps per series")
    parser.add_argument("--evict-mb", type=int, default=64,
                        help="MB written between two cold steps")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--previous", type=Path, default=None,
                        help="source tree of another design, measured alternately")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(measure(args.steps, args.evict_mb)))
        return 0
    trees = {"this tree": ROOT}
    if args.previous is not None:
        if not (args.previous / "spm_runtime" / "controller_node.py").is_file():
            sys.exit(f"--previous {args.previous}: not a source tree of this project")
        trees["previous"] = args.previous.resolve()
    runs: dict[str, list[dict]] = {name: [] for name in trees}
    for r in range(args.repeat):
        for name, tree in trees.items():
            runs[name].append(run_tree(tree, args.steps, args.evict_mb))
            print(f"repetition {r + 1}/{args.repeat}: {name} done", file=sys.stderr)
    print(f"µs of thread CPU per step, median over {args.repeat} repetitions "
          f"({args.steps} steps each; cold: {args.evict_mb} MB written between steps)")
    header = "".join(f"{f'{name} {label}':>20}" for name in trees for label in ("warm", "cold"))
    print(f"{'part':<15}{header}")
    for part in PARTS:
        cells = "".join(
            f"{statistics.median(run[label][part] for run in runs[name]):>20.1f}"
            for name in trees for label in ("warm", "cold"))
        print(f"{part:<15}{cells}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
