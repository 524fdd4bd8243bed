"""ROS 2 recorder node: every topic of a run into one MCAP file (rosbag2's ros2 profile).

Serialized messages are taken as they come off the wire (raw subscriptions, no decoding) and
written with their rosbag2-format ``ros2msg`` schemas embedded, message encoding cdr, zstd
compressed chunks: `ros2 bag`, Foxglove and the rosbags library read the file. A metadata
record ``spm_aec`` carries the scenario, the parameters and the software version.

Ctrl-C, SIGTERM or the end of the run close the file properly (summary and footer written);
a killed recorder leaves every complete chunk readable by a streaming reader.

    ros2 run spm_aec recorder --ros-args -p output:=run.mcap -p scenario:=s2_fault_bus1
"""

from __future__ import annotations

import importlib
import sys
import time
from pathlib import Path

import rclpy
from mcap.writer import CompressionType, Writer
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Bool

from spm_sim import topics
from spm_sim.analysis.bag import METADATA_NAME
from spm_sim.analysis.schema import ros2msg_schema, schema_name
from spm_sim.cli import software_version
from spm_sim.runtime import qos
from spm_sim.runtime.spin import StopRequest, make_executor
from spm_sim.scenario import load_scenario

CHUNK_BYTES = 1 << 20  # a killed recorder loses at most the chunk being filled


def run_topics(n_machines: int) -> list[tuple[str, str, QoSProfile]]:
    """(topic, type, QoS) of everything a run publishes."""
    out = [
        (topics.CLOCK, "rosgraph_msgs/msg/Clock", qos.CLOCK_QOS),
        (topics.SNAPSHOT, "spm_msgs/msg/SystemSnapshot", qos.SNAPSHOT_QOS),
        (topics.EVENTS, "spm_msgs/msg/ScenarioEvent", qos.EVENTS_QOS),
        (topics.STATUS, "spm_msgs/msg/SimulatorStatus", qos.STATUS_QOS),
    ]
    for j in range(1, n_machines + 1):
        out += [
            (topics.measurement_topic(j), "spm_msgs/msg/MachineMeasurement", qos.MEASUREMENT_QOS),
            (topics.command_topic(j), "spm_msgs/msg/ExcitationCommand", qos.COMMAND_QOS),
            (topics.controller_status_topic(j), "spm_msgs/msg/ControllerStatus",
             qos.STATUS_QOS),
        ]
    return out


def message_class(type_name: str) -> type:
    package, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


class McapRunWriter:
    """One MCAP file in the ros2 profile; channels registered on first use."""

    def __init__(self, path: Path, metadata: dict[str, str]) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._stream = path.open("wb")
        self._writer = Writer(self._stream, chunk_size=CHUNK_BYTES,
                              compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library=f"spm_aec {software_version()}")
        self._writer.add_metadata(METADATA_NAME, metadata)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence = 0
        self.messages = 0

    def add_channel(self, topic: str, type_name: str) -> int:
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=schema_name(type_name), encoding="ros2msg",
                data=ros2msg_schema(type_name).encode())
        channel = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name])
        self._channels[topic] = channel
        return channel

    def write(self, channel: int, data: bytes, log_time_ns: int) -> None:
        self._writer.add_message(channel_id=channel, log_time=log_time_ns, data=data,
                                 publish_time=log_time_ns, sequence=self._sequence)
        self._sequence += 1
        self.messages += 1

    def close(self) -> None:
        if self._stream.closed:
            return
        self._writer.finish()
        self._stream.close()


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__("recorder")
        output = self.declare_parameter("output", "runs/run.mcap").value
        scenario_ref = self.declare_parameter("scenario", "s2_fault_bus1").value
        kind = self.declare_parameter("controller_kind", "").value
        params_file = self.declare_parameter("parameters_file", "").value
        n_override = int(self.declare_parameter("n_machines", 0).value)
        overrides = self.declare_parameter("run_overrides", "{}").value  # JSON, e.g. t_end
        scenario = load_scenario(scenario_ref)
        n_machines = n_override or self._machine_count(scenario)
        metadata = {
            "scenario_name": scenario.name,
            "scenario_yaml": Path(scenario.source).read_text(),
            "controller_kind": kind,
            "parameters_yaml": Path(params_file).read_text() if params_file else "",
            "software_version": software_version(),
            "run_overrides": overrides,
        }
        self.writer = McapRunWriter(Path(output), metadata)
        self.last_message = time.monotonic()
        self.subscriptions_by_topic = {}
        for topic, type_name, profile in run_topics(n_machines):
            channel = self.writer.add_channel(topic, type_name)
            self.subscriptions_by_topic[topic] = self.create_subscription(
                message_class(type_name), topic,
                lambda data, c=channel: self.on_message(c, data), profile, raw=True)
        # The simulator waits for this before step 0, so no sample of the run goes unrecorded.
        self.ready_pub = self.create_publisher(Bool, topics.RECORDER_READY, qos.STATUS_QOS)
        self.ready = False
        self.ready_timer = self.create_timer(0.2, self.check_ready)
        self.get_logger().info(f"recording {len(self.subscriptions_by_topic)} topics to {output}")

    def check_ready(self) -> None:
        """Ready once every recorded topic has its publisher matched."""
        unmatched = [t for t, sub in self.subscriptions_by_topic.items()
                     if sub.get_publisher_count() < 1]
        if unmatched:
            return
        self.ready = True
        self.ready_pub.publish(Bool(data=True))
        self.ready_timer.cancel()
        self.get_logger().info("every topic matched: ready")

    @staticmethod
    def _machine_count(scenario) -> int:
        from spm_sim.case import load_case

        return load_case(scenario.case).n_gen

    def on_message(self, channel: int, data: bytes) -> None:
        self.writer.write(channel, data, time.time_ns())
        self.last_message = time.monotonic()

    def close(self) -> None:
        self.writer.close()
        self.get_logger().info(
            f"closed {self.writer.path}: {self.writer.messages} messages")


DRAIN_QUIET_S = 0.5  # on a stop request, record until nothing came for this long
DRAIN_MAX_S = 10.0


def record(node: RecorderNode, stop: StopRequest) -> None:
    executor = make_executor()
    executor.add_node(node)
    while rclpy.ok() and not stop.requested:
        executor.spin_once(timeout_sec=0.1)
    drain_until = time.monotonic() + DRAIN_MAX_S
    node.last_message = max(node.last_message, time.monotonic())  # quiet counted from now
    while rclpy.ok() and time.monotonic() < drain_until \
            and time.monotonic() - node.last_message < DRAIN_QUIET_S:
        executor.spin_once(timeout_sec=0.05)


def main(args: list[str] | None = None) -> int:
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopRequest()  # on a stop, the recorder still takes what is in flight
    stop.install()
    try:
        node = RecorderNode()
    except (ValueError, OSError) as exc:
        rclpy.logging.get_logger("recorder").error(f"bad configuration: {exc}")
        rclpy.try_shutdown()
        return 2
    try:
        record(node, stop)
    except ExternalShutdownException:
        pass
    finally:
        node.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
