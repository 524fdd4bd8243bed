#!/usr/bin/env python3
"""Benchmark of a composed run's direct route (spm_runtime.routes.Route): thread CPU per
message handed to the local subscriber, the project's route (a look at the graph at most
every RECHECK_S) against the previous design's (the publisher's matched count read at every
publish, commit 3e3f49c), side by side.

One process, a real rclpy publisher whose topic has one raw subscription in the same node
(the local subscriber a composed run connects), matched before measuring; the message is a
measurement's CDR bytes, the callback does nothing, so the figure is the route's own cost.
A composed step publishes 108 messages through routes (54 measurements, 54 commands).
Interleaved repetitions; per way the median thread CPU per message (time.thread_time).

    .venv/bin/python scripts/bench_routes.py [--messages 20000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from typing import Any

import rclpy
from rclpy.node import Node
from rclpy.serialization import serialize_message
from spm_msgs.msg import MachineMeasurement

from spm_runtime.dds import free_domain_id, ros_environment
from spm_runtime.qos import lockstep_profiles
from spm_runtime.routes import Route

TOPIC = "/bench_routes/measurement"
STEP_MESSAGES = 108


class LookEveryPublish(Route):
    """The previous design's route: the matched count read at every publish."""

    __slots__ = ()

    def publish(self, message: bytes | Any) -> None:
        local = self.local
        if local is not None and self.publisher.get_subscription_count() <= 1:
            local(message if isinstance(message, bytes) else serialize_message(message))
        else:
            self.publisher.publish(message)


def cpu_per_message(route: Route, data: bytes, n: int) -> float:
    start = time.thread_time()
    for _ in range(n):
        route.publish(data)
    return (time.thread_time() - start) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--messages", type=int, default=20000, help="messages per measurement")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()

    os.environ.update(ros_environment(free_domain_id(), many_participants=False))
    rclpy.init()
    node = Node("bench_routes")
    qos, _ = lockstep_profiles(False)
    node.create_subscription(MachineMeasurement, TOPIC, lambda _: None, qos, raw=True)
    publisher = node.create_publisher(MachineMeasurement, TOPIC, qos)
    routes = {"look at every publish (previous)": LookEveryPublish(publisher),
              "look every RECHECK_S": Route(publisher)}
    for route in routes.values():
        route.connect(lambda _: None)
    deadline = time.monotonic() + 10.0
    while publisher.get_subscription_count() < 1:
        if time.monotonic() > deadline:
            raise SystemExit("the local subscription never matched")
        rclpy.spin_once(node, timeout_sec=0.05)
    data = serialize_message(MachineMeasurement())

    results: dict[str, list[float]] = {name: [] for name in routes}
    for _ in range(args.repeat):
        for name, route in routes.items():
            results[name].append(cpu_per_message(route, data, args.messages))

    print(f"thread CPU µs per message through a direct route, median of {args.repeat} "
          f"interleaved repetitions of {args.messages} messages")
    print(f"{'route':<34} {'µs/message':>10} {'ms per step':>12}")
    for name, values in results.items():
        us = statistics.median(values)
        print(f"{name:<34} {us:>10.2f} {us * STEP_MESSAGES / 1e3:>12.3f}")
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
