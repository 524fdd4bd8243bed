"""A tiny ROS 2 peer for the message round-trip test (run as its own process).

  python ros_peer.py pub TOPIC   publish a fixed MachineMeasurement every 50 ms
  python ros_peer.py sub TOPIC   print the first message received as JSON, then exit
"""

import json
import sys

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from spm_msgs.msg import MachineMeasurement

QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def sample() -> MachineMeasurement:
    m = MachineMeasurement()
    m.header.stamp.sec, m.header.stamp.nanosec = 12, 340_000_000
    m.header.frame_id = "machine_54"
    m.machine_index, m.bus, m.step = 54, 116, 2**40 + 7
    m.v_t, m.delta_rel, m.omega = 1.0123456789, -0.5, 3.0e-3
    m.p_e, m.q_e, m.e_q_prime, m.e_fd = 4.5, -1.25, 1.1, 2.2
    return m


def as_dict(m: MachineMeasurement) -> dict:
    fields = ["machine_index", "bus", "step", "v_t", "delta_rel", "omega", "p_e", "q_e",
              "e_q_prime", "e_fd"]
    out = {name: getattr(m, name) for name in fields}
    out["stamp"] = [m.header.stamp.sec, m.header.stamp.nanosec]
    out["frame_id"] = m.header.frame_id
    return out


def main() -> None:
    role, topic = sys.argv[1], sys.argv[2]
    rclpy.init()
    node = Node(f"ros_peer_{role}")
    if role == "pub":
        pub = node.create_publisher(MachineMeasurement, topic, QOS)
        node.create_timer(0.05, lambda: pub.publish(sample()))
        rclpy.spin(node)
        return
    received: list[MachineMeasurement] = []
    node.create_subscription(MachineMeasurement, topic, received.append, QOS)
    while rclpy.ok() and not received:
        rclpy.spin_once(node, timeout_sec=0.1)
    print(json.dumps(as_dict(received[0])), flush=True)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
