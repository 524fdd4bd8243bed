"""The wait-set loop and the callback loop (spm_runtime.spin.TakeLoop, CallbackLoop) with real
rclpy in this process: what they serve, a subscription left out once its node needs it no
more, and (the callback loop) a handler's error raised in the main thread."""

import dataclasses
import os
import time

import pytest
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from spm_runtime.auth import RunKeys, write_key_file
from spm_runtime.controller_node import ControllerNode
from spm_runtime.dds import free_domain_id, ros_environment
from spm_runtime.spin import CallbackLoop, Loop, TakeLoop
from spm_runtime.wire import MeasurementEncoder, OutgoingSample
from spm_sim.interface import MachineId
from spm_sim.scenario import load_scenario
from spm_sim.simulator import Simulator

QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture
def ros(monkeypatch):
    """rclpy initialized in this process, on a domain of its own."""
    for key, value in ros_environment(free_domain_id(), many_participants=False).items():
        if os.environ.get(key) != value:
            monkeypatch.setenv(key, value)
    rclpy.init()
    yield
    rclpy.shutdown()


def serve_until(loop: Loop, done, timeout_s: float = 10.0) -> None:
    give_up = time.monotonic() + timeout_s
    while not done() and time.monotonic() < give_up:
        loop.spin_once(timeout_sec=0.05)


def test_a_retired_subscription_is_left_unread_and_stays_in_the_graph(ros):
    node, sender = Node("served"), Node("sender")
    got: dict[str, list[str]] = {"a": [], "b": []}
    sub_a = node.create_subscription(String, "/spin_test/a", lambda m: got["a"].append(m.data),
                                     QOS)
    node.create_subscription(String, "/spin_test/b", lambda m: got["b"].append(m.data), QOS)
    pub_a = sender.create_publisher(String, "/spin_test/a", QOS)
    pub_b = sender.create_publisher(String, "/spin_test/b", QOS)
    loop = TakeLoop()
    loop.add_node(node)
    serve_until(loop, lambda: pub_a.get_subscription_count() and pub_b.get_subscription_count())
    pub_a.publish(String(data="1"))
    pub_b.publish(String(data="1"))
    serve_until(loop, lambda: got["a"] and got["b"])
    assert got == {"a": ["1"], "b": ["1"]}

    loop.retire(sub_a)
    loop.retire(sub_a)  # twice: nothing more happens
    pub_a.publish(String(data="2"))
    pub_b.publish(String(data="2"))
    serve_until(loop, lambda: len(got["b"]) == 2)
    serve_until(loop, lambda: False, timeout_s=0.3)  # time for a's message to arrive too
    assert got == {"a": ["1"], "b": ["1", "2"]}
    assert sub_a in node.subscriptions and pub_a.get_subscription_count() == 1
    node.destroy_node()
    sender.destroy_node()


def test_a_controller_stops_waiting_for_the_operating_point_once_it_has_joined(ros, tmp_path):
    keys = RunKeys.fresh()
    key_file = write_key_file(tmp_path / "run.key", keys)
    node = ControllerNode(lean=True, namespace=MachineId(1).namespace, parameter_overrides=[
        Parameter("machine_index", value=1), Parameter("auth.key_file", value=str(key_file))])
    loop = TakeLoop()
    loop.add_node(node)
    served = {sub.topic_name for sub in node.subscriptions}
    assert served == {MachineId(1).measurement_topic, MachineId(1).operating_point_topic}
    assert len(loop._handles) == 2

    sim = Simulator(load_scenario("s2_fault_bus1"))
    encoder = MeasurementEncoder(sim.machine_buses, keys)
    sample = OutgoingSample(encoder, dataclasses.replace(sim.measurements(), step=0))[0]
    node.on_bytes(sample)  # step 0: joined, the equilibrium from this sample
    assert node.joined
    assert loop._handles == [sub.handle for sub in node.subscriptions
                             if sub.topic_name == MachineId(1).measurement_topic]
    assert node.operating_point_sub in node.subscriptions  # the graph is unchanged
    node.destroy_node()


def test_the_callback_loop_handles_each_message_once_in_order_until_retired(ros):
    """(In one process Fast DDS delivers in the publishing thread: which thread handles a
    message between processes is the runs' part.)"""
    node, sender = Node("served_by_callbacks"), Node("sender")
    got: dict[str, list[str]] = {"a": [], "b": []}

    def keep(key):
        return lambda m: got[key].append(m.data)

    sub_a = node.create_subscription(String, "/spin_test/cb_a", keep("a"), QOS)
    node.create_subscription(String, "/spin_test/cb_b", keep("b"), QOS)
    pub_a = sender.create_publisher(String, "/spin_test/cb_a", QOS)
    pub_b = sender.create_publisher(String, "/spin_test/cb_b", QOS)
    loop = CallbackLoop()
    loop.add_node(node)
    serve_until(loop, lambda: pub_a.get_subscription_count()
                and pub_b.get_subscription_count())
    for k in range(5):
        pub_a.publish(String(data=str(k)))
        pub_b.publish(String(data=str(k)))
    serve_until(loop, lambda: len(got["a"]) == 5 and len(got["b"]) == 5)
    assert got["a"] == got["b"] == ["0", "1", "2", "3", "4"]

    loop.retire(sub_a)  # left unread from now on, and still in the graph
    pub_a.publish(String(data="5"))
    pub_b.publish(String(data="5"))
    serve_until(loop, lambda: len(got["b"]) == 6)
    serve_until(loop, lambda: False, timeout_s=0.3)  # time for a's message too
    assert len(got["a"]) == 5 and got["b"][-1] == "5"
    assert sub_a in node.subscriptions and pub_a.get_subscription_count() == 1

    loop.shutdown()  # no more callbacks: what comes now is not handled
    pub_b.publish(String(data="6"))
    time.sleep(0.3)
    assert len(got["b"]) == 6
    node.destroy_node()
    sender.destroy_node()


def test_an_error_in_a_callback_is_raised_by_the_callback_loop_in_the_main_thread(ros):
    node, sender = Node("failing_by_callbacks"), Node("sender")

    def fail(msg):
        raise ValueError(f"cannot handle {msg.data}")

    node.create_subscription(String, "/spin_test/cb_fail", fail, QOS)
    pub = sender.create_publisher(String, "/spin_test/cb_fail", QOS)
    loop = CallbackLoop()
    loop.add_node(node)
    serve_until(loop, lambda: pub.get_subscription_count())
    pub.publish(String(data="x"))
    with pytest.raises(ValueError, match="cannot handle x"):
        serve_until(loop, lambda: False, timeout_s=5.0)
    loop.shutdown()
    node.destroy_node()
    sender.destroy_node()
