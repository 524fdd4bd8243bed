#!/usr/bin/env python3
"""Benchmark of the messages of every step besides the lockstep's: the simulator's
SystemSnapshot and SimulatorStatus and a controller's ControllerStatus, published through
rclpy as CDR bytes from spm_runtime.wire's encoders (the project's design) against rclpy message
objects built and published as the previous design did (commit b97e841), with and without the
recording's serialized copy.

One process, real rclpy publishers (each topic with a subscriber in a second node of the
process, spun between repetitions, so that Fast DDS delivers every message); the S2 scenario's
initial snapshot (118 buses, 54 machines). Interleaved repetitions; per way the median thread
CPU per message (time.thread_time).

    .venv/bin/python scripts/bench_step_messages.py [--messages 2000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from collections.abc import Callable

import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.serialization import serialize_message
from spm_msgs.msg import ControllerStatus, SimulatorStatus, SystemSnapshot

from spm_runtime.dds import free_domain_id, ros_environment
from spm_runtime.wire import message_encoder, sim_time, snapshot_bytes, stamp_fields
from spm_sim import interface
from spm_sim.scenario import load_scenario
from spm_sim.simulator import Simulator


# --- the previous design (commit b97e841): message objects --------------------------------
def snapshot_object(snap, u_applied: np.ndarray, machine_buses: np.ndarray) -> SystemSnapshot:
    msg = SystemSnapshot()
    msg.header.stamp = sim_time(snap.t)
    msg.step = snap.step
    msg.bus_numbers = snap.bus_numbers.astype(np.uint32)
    msg.machine_buses = machine_buses.astype(np.uint32)
    for msg_field, value in (("bus_v", snap.bus_v), ("bus_theta", snap.bus_theta),
                             ("delta", snap.delta), ("omega", snap.omega), ("p_e", snap.p_e),
                             ("q_e", snap.q_e), ("e_q_prime", snap.e_q_prime),
                             ("e_d_prime", snap.e_d_prime), ("e_fd", snap.e_fd),
                             ("u", u_applied)):
        setattr(msg, msg_field, np.asarray(value, dtype=np.float64))
    msg.active_event = snap.active_event
    return msg


def status_object(t: float, step: int) -> SimulatorStatus:
    status = SimulatorStatus()
    status.header.stamp = sim_time(t)
    status.state, status.step, status.machines_total, status.machines_ready = 1, step, 54, 54
    status.missed_now, status.rejected_now, status.intruded_now = [], [], []
    status.clamped_now, status.step_wall_ms, status.real_time_factor = [], 9.5, 0.98
    return status


def controller_status_object(t: float, step: int) -> ControllerStatus:
    status = ControllerStatus()
    status.header.stamp = sim_time(t)
    status.machine_index, status.controller_kind, status.last_step = 7, "aec", step
    status.estimates = [float(v) for v in (0.1, 0.2, 0.3, 0.4, 0.5)]
    status.e_q_tilde, status.lyapunov_w = 0.01, 0.002
    status.estimator_kind, status.estimator_state = "measured", 0
    status.e_q_prime_estimate, status.e_q_prime_std = 1.05, math.nan
    return status


# --- the project's design: CDR bytes -------------------------------------------------------
def status_bytes(t: float, step: int) -> bytes:
    return message_encoder(interface.STATUS_TYPE)({
        **stamp_fields(t), "state": 1, "step": step, "machines_total": 54,
        "machines_ready": 54, "missed_now": [], "rejected_now": [], "intruded_now": [],
        "clamped_now": [], "step_wall_ms": 9.5, "real_time_factor": 0.98})


def controller_status_bytes(t: float, step: int) -> bytes:
    return message_encoder(interface.CONTROLLER_STATUS_TYPE)({
        **stamp_fields(t), "machine_index": 7, "controller_kind": "aec", "last_step": step,
        "estimates": (0.1, 0.2, 0.3, 0.4, 0.5), "e_q_tilde": 0.01, "lyapunov_w": 0.002,
        "estimator_kind": "measured", "estimator_state": 0, "e_q_prime_estimate": 1.05,
        "e_q_prime_std": math.nan})


def cpu_per_message(make: Callable[[int], object], publish: Callable[[object], None],
                    record: bool, n: int) -> float:
    """Thread CPU µs per message: build it, (serialize it for the recording,) publish it."""
    start = time.thread_time()
    for k in range(n):
        msg = make(k)
        if record:
            msg = msg if isinstance(msg, bytes) else serialize_message(msg)
        publish(msg)
    return (time.thread_time() - start) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--messages", type=int, default=2000, help="messages per measurement")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()

    os.environ.update(ros_environment(free_domain_id(), many_participants=False))
    rclpy.init()
    sender, receiver = Node("bench_step_messages"), Node("bench_step_messages_rx")
    sim = Simulator(load_scenario("s2_fault_bus1"))
    snap, buses = sim.snapshot(), sim.machine_buses
    u = np.zeros(len(buses))
    kinds = {
        "snapshot": (SystemSnapshot, interface.SNAPSHOT,
                     lambda k: snapshot_object(snap, u, buses),
                     lambda k: snapshot_bytes(snap, u, buses)),
        "simulator status": (SimulatorStatus, interface.STATUS,
                             lambda k: status_object(0.01 * k, k),
                             lambda k: status_bytes(0.01 * k, k)),
        "controller status": (ControllerStatus, "/machine_07/controller_status",
                              lambda k: controller_status_object(0.01 * k, k),
                              lambda k: controller_status_bytes(0.01 * k, k)),
    }
    pubs = {}
    for name, (typ, topic, _, _) in kinds.items():
        pubs[name] = sender.create_publisher(typ, topic, 10)
        receiver.create_subscription(typ, topic, lambda msg: None, 10, raw=True)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and any(p.get_subscription_count() < 1
                                              for p in pubs.values()):
        rclpy.spin_once(receiver, timeout_sec=0.1)

    results: dict[tuple[str, str, bool], list[float]] = {}
    for _ in range(args.repeat):
        for name, (_, _, as_object, as_bytes) in kinds.items():
            for way, make in (("message objects (previous)", as_object), ("bytes", as_bytes)):
                for record in (False, True):
                    us = cpu_per_message(make, pubs[name].publish, record, args.messages)
                    results.setdefault((name, way, record), []).append(us)
                    for _ in range(50):  # let the subscriber take what arrived
                        rclpy.spin_once(receiver, timeout_sec=0.0)

    print(f"thread CPU µs per message, median of {args.repeat} interleaved repetitions of "
          f"{args.messages} messages")
    print(f"{'message':<20} {'way':<28} {'published':>10} {'+ recorded':>11} {'ratio':>6}")
    for name in kinds:
        base = statistics.median(results[(name, "bytes", False)])
        for way in ("message objects (previous)", "bytes"):
            plain = statistics.median(results[(name, way, False)])
            rec = statistics.median(results[(name, way, True)])
            print(f"{name:<20} {way:<28} {plain:>10.1f} {rec:>11.1f} {plain / base:>6.2f}")
    sender.destroy_node()
    receiver.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
