"""ROS 2 recorder node: every topic of a run into one MCAP file (rosbag2's ros2 profile).

Serialized messages are taken as they come off the wire (raw subscriptions, no decoding) and
written with their rosbag2-format ``ros2msg`` schemas embedded, message encoding cdr, zstd
compressed chunks: `ros2 bag`, Foxglove and the rosbags library read the file. A metadata
record ``spm_aec`` carries the scenario, the parameters, the software version, the message
layout and the run id. Given the run id (parameter ``run_id``, hex: the launcher passes it),
the recorder ignores, and counts, every message that carries another run's id (two runs forced
onto one domain); without it, it records whatever comes.

Ctrl-C, SIGTERM or the end of the run close the file properly (summary and footer written);
a killed recorder leaves every complete chunk readable by a streaming reader.

    ros2 run spm_aec recorder --ros-args -p output:=run.mcap -p scenario:=s2_fault_bus1
"""

from __future__ import annotations

import importlib
import struct
import sys
import time
from dataclasses import replace
from pathlib import Path

import rclpy
from mcap.exceptions import McapError
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Bool

from spm_runtime.auth import parse_run_id
from spm_runtime.live import DEFAULT_HOST, OFF, start_feed
from spm_runtime.mcap_format import McapRunWriter, RunChannel, run_metadata
from spm_runtime.qos import STATUS_QOS, profile
from spm_runtime.spin import StopRequest, make_executor
from spm_runtime.wire import RunFilter
from spm_sim import interface
from spm_sim.dynamics import case_machine_data
from spm_sim.scenario import load_scenario

# The recorder's own queue per topic: deeper than the publishers' history, so that a recorder
# that falls behind for a moment (a burst of 54 controller statuses, a flood on a command
# topic) drops nothing it has received; every status of the run is in the file.
RECORDER_DEPTH = 1000
MCAP_MAGIC = b"\x89MCAP0\r\n"  # the file's first and last 8 bytes (MCAP specification)


def recording_problem(path: Path) -> str | None:
    """None when the MCAP file was closed (ends with the magic after its footer); else what
    it holds, read as a stream reader would, and how to complete it."""
    try:
        with path.open("rb") as fh:
            fh.seek(max(0, path.stat().st_size - len(MCAP_MAGIC)))
            if fh.read() == MCAP_MAGIC:
                return None
    except OSError as exc:
        return f"{path}: {exc.strerror}"
    topics: dict[int, str] = {}
    counts: dict[str, int] = {}
    try:
        with path.open("rb") as fh:
            for record in StreamReader(fh, emit_chunks=False).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = topics.get(record.channel_id, "")
                    counts[topic] = counts.get(topic, 0) + 1
    except (McapError, EOFError, ValueError, struct.error):
        pass  # cut short: what was read before the cut is what it holds
    return (f"{path} has no footer; a stream reader gets {sum(counts.values())} messages, "
            f"{counts.get(interface.SNAPSHOT, 0)} snapshots; `spm_aec bag recover {path} "
            "OUT.mcap` makes a complete file of them")


def message_class(type_name: str) -> type:
    package, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__(interface.RECORDER_NODE)
        output = self.declare_parameter("output", "runs/run.mcap").value
        scenario_ref = self.declare_parameter("scenario", "s2_fault_bus1").value
        kind = self.declare_parameter("controller_kind", "").value
        params_file = self.declare_parameter("parameters_file", "").value
        n_override = int(self.declare_parameter("n_machines", 0).value)
        overrides = self.declare_parameter("run_overrides", "{}").value  # JSON, e.g. t_end
        run_id = str(self.declare_parameter("run_id", "").value)  # hex; "" = any run's
        scenario = load_scenario(scenario_ref)
        n_machines = n_override or self._machine_count(scenario)
        self.run_filter = RunFilter(parse_run_id(run_id)) if run_id else None
        metadata = run_metadata(scenario.name, scenario.source, kind, params_file, overrides,
                                run_id)
        live = start_feed(str(self.declare_parameter("live_host", DEFAULT_HOST).value),
                          int(self.declare_parameter("live_port", OFF).value))
        self.writer = McapRunWriter(Path(output), metadata, live)
        self.last_message = time.monotonic()
        self.subscriptions_by_topic = {}
        for spec in interface.run_topics(n_machines):
            channel = self.writer.add_channel(spec.topic, spec.type_name)
            self.subscriptions_by_topic[spec.topic] = self.create_subscription(
                message_class(spec.type_name), spec.topic,
                lambda data, c=channel, s=spec: self.on_message(c, s.topic, s.type_name, data),
                profile(replace(spec.qos, depth=max(spec.qos.depth, RECORDER_DEPTH))), raw=True)
        # The simulator waits for this before step 0, so no sample of the run goes unrecorded.
        self.ready_pub = self.create_publisher(Bool, interface.RECORDER_READY, STATUS_QOS)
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
        return len(case_machine_data(scenario.case, scenario.dynamics))

    def on_message(self, channel: RunChannel, topic: str, type_name: str, data: bytes) -> None:
        self.last_message = time.monotonic()
        if self.run_filter is not None and not self.run_filter.admits(topic, type_name, data):
            return
        self.writer.write(channel, data, time.time_ns())

    def close(self) -> None:
        self.writer.close()
        ignored = "" if self.run_filter is None else f"; {self.run_filter.summary()}"
        self.get_logger().info(
            f"closed {self.writer.path}: {self.writer.messages} messages{ignored}")
        if self.writer.live is not None:
            self.get_logger().info(self.writer.live.summary())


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
