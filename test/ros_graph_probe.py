"""Reads the live ROS graph and prints it as JSON (run as its own process, in the run's domain).

  python ros_graph_probe.py graph N            wait until N controller nodes are visible,
                                               print every node's subscriptions and publishers
  python ros_graph_probe.py wrong-command J K  publish on machine J's command topic a command
                                               that claims to be machine K's (must be refused)
  python ros_graph_probe.py bad-measurement J KEY  send machine J's controller a valid
                                               measurement of the run of key file KEY, then one
                                               with NaN, print both answers
  python ros_graph_probe.py snapshots N        subscribe to /grid/snapshot, print the steps of
                                               the first N snapshots received
"""

import json
import sys
import time

import rclpy
from rclpy.node import Node
from spm_msgs.msg import ExcitationCommand, MachineMeasurement, SystemSnapshot

from spm_runtime.auth import read_key_file
from spm_runtime.qos import COMMAND_QOS, MEASUREMENT_QOS, SNAPSHOT_QOS
from spm_runtime.wire import tag_measurement
from spm_sim import interface
from spm_sim.interface import MachineId


def graph(node: Node, expected: int) -> dict:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.2)
        names = node.get_node_names_and_namespaces()
        controllers = [(n, ns) for n, ns in names if n == "controller"]
        if len(controllers) >= expected:
            break
    out = {}
    for name, ns in node.get_node_names_and_namespaces():
        key = f"{ns.rstrip('/')}/{name}"
        out[key] = {
            "subscriptions": sorted(t for t, _ in
                                    node.get_subscriber_names_and_types_by_node(name, ns)),
            "publishers": sorted(t for t, _ in
                                 node.get_publisher_names_and_types_by_node(name, ns)),
        }
    return out


def wrong_command(node: Node, topic_machine: int, claimed: int) -> dict:
    pub = node.create_publisher(ExcitationCommand, MachineId(topic_machine).command_topic,
                                COMMAND_QOS)
    deadline = time.monotonic() + 30
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
    for step in range(200):  # whatever step the run is at, some of these land in it
        pub.publish(ExcitationCommand(machine_index=claimed, step=step, u=0.5,
                                      controller_kind="intruder"))
        rclpy.spin_once(node, timeout_sec=0.01)
    return {"matched": pub.get_subscription_count()}


def bad_measurement(node: Node, j: int, key_file: str) -> dict:
    """A valid sample (the controller takes it as its equilibrium), then a NaN one."""
    run_id = list(read_key_file(key_file).run_id)
    answers: dict[int, ExcitationCommand] = {}
    node.create_subscription(ExcitationCommand, MachineId(j).command_topic,
                             lambda m: answers.setdefault(m.step, m), COMMAND_QOS)
    pub = node.create_publisher(MachineMeasurement, MachineId(j).measurement_topic, MEASUREMENT_QOS)
    signer = read_key_file(key_file).signer(j)  # tagged as the run's simulator tags them
    good = tag_measurement(MachineMeasurement(
        machine_index=j, step=0, run_id=run_id, v_t=1.0, delta_rel=0.3, omega=0.0, p_e=1.0,
        q_e=0.2, e_q_prime=1.05, e_fd=1.8), signer)
    bad = tag_measurement(MachineMeasurement(
        machine_index=j, step=1, run_id=run_id, v_t=float("nan"), delta_rel=0.3, omega=0.0,
        p_e=1.0, q_e=0.2, e_q_prime=1.2, e_fd=1.8), signer)
    deadline = time.monotonic() + 60
    for msg in (good, bad):
        while msg.step not in answers and time.monotonic() < deadline:
            pub.publish(msg)  # re-sent until answered: the controller answers repeats from cache
            rclpy.spin_once(node, timeout_sec=0.2)
    return {str(k): {"u": v.u, "status": v.status, "rejected": v.rejected_inputs}
            for k, v in answers.items()}


def snapshots(node: Node, n: int) -> dict:
    steps: list[int] = []
    node.create_subscription(SystemSnapshot, interface.SNAPSHOT,
                             lambda msg: steps.append(msg.step), SNAPSHOT_QOS)
    deadline = time.monotonic() + 60
    while len(steps) < n and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.2)
    return {"steps": steps[:n]}


def main() -> None:
    rclpy.init()
    node = Node("graph_probe")
    if sys.argv[1] == "graph":
        result = graph(node, int(sys.argv[2]))
    elif sys.argv[1] == "snapshots":
        result = snapshots(node, int(sys.argv[2]))
    elif sys.argv[1] == "bad-measurement":
        result = bad_measurement(node, int(sys.argv[2]), sys.argv[3])
    else:
        result = wrong_command(node, int(sys.argv[2]), int(sys.argv[3]))
    print(json.dumps(result), flush=True)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
