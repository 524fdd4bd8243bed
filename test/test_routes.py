"""spm_runtime.routes with real rclpy: a route delivers to its local subscriber directly while
that is the topic's only subscriber (the bytes published, or the value sent), through DDS once
another one is matched (after a look at the graph), and directly again when it has left. Run
in a process of its own (its own DDS participant on the test's random domain): this file is
also the probe."""

from __future__ import annotations

import json
import subprocess
import sys
import time

TOPIC = "/route_probe/measurement"


def probe() -> dict[str, list[str]]:
    """What each of three publishes reached: 'direct' (the route's callback), 'dds-local'
    (the local node's own subscription), 'observer' (a second node's subscription)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from spm_msgs.msg import MachineMeasurement

    from spm_runtime.qos import lockstep_profiles
    from spm_runtime.routes import Route

    rclpy.init()
    qos, _ = lockstep_profiles(False)
    local_node, observer_node = rclpy.create_node("local"), rclpy.create_node("observer")
    executor = SingleThreadedExecutor()
    executor.add_node(local_node)
    executor.add_node(observer_node)
    seen: list[str] = []
    local_node.create_subscription(MachineMeasurement, TOPIC,
                                   lambda _: seen.append("dds-local"), qos, raw=True)
    route = Route(local_node.create_publisher(MachineMeasurement, TOPIC, qos))
    route.connect(lambda got: seen.append("direct" if got == data else f"direct {got}"))
    data = rclpy.serialization.serialize_message(MachineMeasurement())

    def matched(count: int) -> None:
        deadline = time.monotonic() + 20.0
        while route.publisher.get_subscription_count() != count:
            assert time.monotonic() < deadline, f"never {count} subscriber(s) matched"
            executor.spin_once(timeout_sec=0.05)

    def publish(send: bool) -> list[str]:
        seen.clear()
        route.recheck()
        if send:  # the value to a local subscriber, its bytes made only for DDS
            route.send(lambda: "value", lambda: data)
        else:
            route.publish(data)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        return sorted(seen)

    def both(state: str) -> None:
        reached[state] = publish(send=False)
        reached[state + ", sent"] = publish(send=True)

    reached: dict[str, list[str]] = {}
    matched(1)
    both("alone")
    observer = observer_node.create_subscription(
        MachineMeasurement, TOPIC, lambda _: seen.append("observer"), qos, raw=True)
    matched(2)
    both("observed")
    observer_node.destroy_subscription(observer)
    matched(1)
    both("alone again")
    rclpy.shutdown()
    return reached


def test_a_route_goes_direct_alone_and_through_dds_when_observed(ros_env):
    result = subprocess.run([sys.executable, __file__], env=ros_env, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-3000:]
    reached = json.loads(result.stdout.strip().splitlines()[-1])
    assert reached == {"alone": ["direct"], "alone, sent": ["direct value"],
                       "observed": ["dds-local", "observer"],
                       "observed, sent": ["dds-local", "observer"],
                       "alone again": ["direct"], "alone again, sent": ["direct value"]}


if __name__ == "__main__":
    print(json.dumps(probe()))
