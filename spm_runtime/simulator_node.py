"""ROS 2 grid-simulator node: the DAE plant in lockstep with the controller nodes.

A thin adapter around spm_sim.simulator.Simulator. At sample k it publishes /clock and every
machine's measurement on that machine's own topic, collects the commands answering step k
(until a per-step deadline; a machine whose answer is late is sent its sample again), publishes
the system snapshot, then advances the DAE to t_{k+1} holding the commands (zero-order hold).
In "realtime" mode it paces itself to the wall clock: a command that has not answered step k
by the end of the period counts as missed, and the latest one received is held.

With ``record`` set, the simulator records the run itself (spm_runtime.mcap_format): every
measurement it sends and command it takes (the bytes as on the wire), its snapshots, events,
status and /clock, and the controllers' status from a subscription of its own; the same
file, topics and schemas as the recorder process writes.

    ros2 run spm_aec simulator --ros-args -p scenario:=config/scenarios/s2_fault_bus1.yaml

Longer than 500 lines because the node's parameters, its two loops (wait set and executor),
its two wire formats and its in-process recording share one step's state; the step logic
itself lives in spm_runtime.lockstep and spm_sim.simulator.
"""

from __future__ import annotations

import math
import struct
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from spm_msgs.msg import (
    ExcitationCommand,
    MachineMeasurement,
    ScenarioEvent,
    SimulatorStatus,
    SystemSnapshot,
)
from std_msgs.msg import Bool

from aec_node.kinds import plant_scenario
from aec_node.settings import read_parameters_file
from spm_runtime import realtime_os
from spm_runtime.auth import KEY_FILE_PARAMETER, run_key_file
from spm_runtime.exit_codes import (
    EXIT_CONFIG,
    EXIT_DIVERGED,
    EXIT_HANDSHAKE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_REALTIME_LOST,
)
from spm_runtime.links import run_links
from spm_runtime.live import DEFAULT_HOST, OFF, start_feed
from spm_runtime.lockstep import (
    Admission,
    CommandBoard,
    CommandGate,
    Pacing,
    RunRecording,
    input_limits,
)
from spm_runtime.mcap_format import REALTIME_COMPRESSION, SchemaError, run_metadata
from spm_runtime.qos import (
    CLOCK_QOS,
    EVENTS_QOS,
    SNAPSHOT_QOS,
    STATUS_QOS,
    lockstep_profiles,
    profile,
)
from spm_runtime.realtime_os import REALTIME_GIL_INTERVAL_S, REALTIME_PRIORITY, RealtimeOptions
from spm_runtime.routes import Route, SubscriberLook
from spm_runtime.spin import LOOPS, install_sigterm_as_shutdown, make_loop
from spm_runtime.status_listener import StatusListener
from spm_runtime.step_trace import StepTrace
from spm_runtime.throttle import Throttle
from spm_runtime.wire import (
    RUN_ID,
    WIRES,
    CommandDecoder,
    MeasurementEncoder,
    OutgoingSample,
    OwnCommand,
    command_fields,
    event_message,
    fill_measurements,
    measurement_messages,
    message_encoder,
    report_message,
    sim_time,
    snapshot_bytes,
    stamp_fields,
)
from spm_sim import interface
from spm_sim.events import event_record
from spm_sim.interface import MachineId, wire_indices
from spm_sim.paths import config_dir
from spm_sim.scenario import ScenarioError, load_scenario
from spm_sim.sensors import MeasurementModel, describe
from spm_sim.simulator import SimulationDiverged, Simulator, unit_field_limits

MODES = ("lockstep", "realtime")
TAKE_PASS_S = 1e-4  # realtime: the shortest wait of a step, to take what is waiting
# realtime: the last stretch before a tick is a plain sleep, not the wait set's: a pass of the
# wait set (every subscription added again, rcl's timed wait) wakes 0.4-0.5 ms after its
# timeout, which was the median lag (docs/performance.md, "Realtime")
TICK_SLEEP_S = 1e-3
MISSING = ("hold", "zero")


class SimulatorNode(Node):
    def __init__(self) -> None:
        super().__init__(interface.SIMULATOR_NODE)
        scenario = load_scenario(self.declare_parameter("scenario", "s2_fault_bus1").value)
        # the run's overrides of the scenario (the launcher passes them; "" = the scenario's):
        # the plant depends on the controller kinds with exciter_input controller_es
        # controller_kind: the run's label (the recording's metadata), and every machine's
        # kind when it names one; controller_kinds: each machine's, comma-separated (the
        # launcher's plan); the plant learns each kind's role (aec_node.kinds.plant_scenario)
        kind = str(self.declare_parameter("controller_kind", "").value)
        self.controller_kind = kind
        per_machine = str(self.declare_parameter("controller_kinds", "").value)
        if per_machine:
            scenario = scenario.with_controller_kinds(per_machine.split(","))
        elif kind and kind != "mixed":
            scenario = scenario.with_(controllers={"default": kind})
        scenario = plant_scenario(scenario)
        exciter_input = self.declare_parameter("exciter_input", "").value
        if exciter_input:
            scenario = scenario.with_(exciter_input=exciter_input)
        runtime = scenario.runtime
        self.mode = self._choice("mode", runtime.get("mode", "lockstep"), MODES)
        self.deadline_s = self._positive("deadline_s", runtime.get("deadline_s", 2.0))
        self.handshake_timeout_s = self._positive(
            "handshake_timeout_s", runtime.get("handshake_timeout_s", 120.0))
        self.resend_s = self._positive("resend_s", 0.2)  # handshake: re-send step 0
        # lockstep: re-send a sample to a machine whose answer is this late (a lost
        # measurement or command; best-effort QoS). Answers normally take a few ms.
        self.resend_after_s = self._positive("resend_after_s", 0.05)
        self.realtime_factor = self._positive("realtime_factor", 1.0)
        # realtime: a step that starts more than this late ends the run (EXIT_REALTIME_LOST),
        # for runs that must hold the wall clock; 0 = no limit
        self.max_lag_s = float(self.declare_parameter(
            "max_lag_s", float(runtime.get("max_lag_s", 0.0))).value)
        if not (math.isfinite(self.max_lag_s) and self.max_lag_s >= 0):
            raise ValueError(f"parameter max_lag_s must be >= 0, got {self.max_lag_s!r}")
        # the loop thread's scheduling, CPUs and memory (spm_runtime.realtime_os)
        self.os_options = RealtimeOptions(
            int(self.declare_parameter("rt_priority", int(runtime.get(
                "rt_priority", REALTIME_PRIORITY if self.mode == "realtime" else 0))).value),
            RealtimeOptions.parse_cpus(str(self.declare_parameter(
                "cpus", str(runtime.get("cpus", ""))).value)),
            bool(self.declare_parameter("lock_memory", bool(runtime.get("lock_memory", False))
                                        ).value),
            float(self.declare_parameter("gil_interval_s", float(runtime.get(
                "gil_interval_s", REALTIME_GIL_INTERVAL_S if self.mode == "realtime" else 0.0
            ))).value))
        # /clock every n-th sample. Each /clock wakes all 55 other processes; the nodes take
        # their sample times from the message stamps and need /clock only for ROS time, so
        # 10 (0.1 s of simulated time at dt_control = 10 ms) costs nothing and measured +70%
        # lockstep throughput with 54 controller processes. 1 = every sample.
        self.clock_every = max(1, int(self.declare_parameter("clock_every", 10).value))
        self.expect_commands = bool(self.declare_parameter("expect_commands", True).value)
        self.wait_for_recorder = bool(self.declare_parameter("wait_for_recorder", False).value)
        # observers of /grid/status (the launcher, the recorder) that must be matched before
        # step 0, so that none of them misses the run
        self.status_subscribers = int(self.declare_parameter("status_subscribers", 0).value)
        self.wire = self._choice("wire", "bytes", WIRES)
        loop_kind = self._choice("loop", "waitset", LOOPS)
        self.lockstep_reliable = bool(self.declare_parameter("lockstep_reliable", False).value)
        drop = float(self.declare_parameter("drop_fraction", 0.0).value)
        seed = int(self.declare_parameter("drop_seed", 1).value)
        links_json = str(self.declare_parameter("links", "").value)  # a deployment's links
        self.recorder_ready = False
        missing = self._choice("missing_command", runtime.get("missing_command", "hold"),
                               MISSING)
        lost_after = int(self.declare_parameter("lost_after_steps", 5).value)
        t_end = float(self.declare_parameter("t_end", math.nan).value)
        if math.isfinite(t_end):  # a shorter run drops the events beyond its horizon
            scenario = scenario.with_horizon(t_end)
        self.sim = Simulator(scenario)
        self.m = self.sim.n_machines
        # communication filters (spm_runtime.links); a re-send waits for the delayed answer too
        self.links = run_links(runtime.get("links"), links_json, drop, seed, self.m)
        self.resend_after_s += self.links.config.resend_margin()
        self.board = CommandBoard(self.m, missing, max(1, lost_after))
        # only the genuine controller's command of the step, within the plant's input limit
        self.keys = run_key_file(self.declare_parameter(KEY_FILE_PARAMETER, "").value)
        self.params_file = str(self.declare_parameter("parameters_file", "").value)
        kinds = [scenario.controller_kind(j) for j in range(self.m)]
        self.gate = CommandGate(self.keys, input_limits(
            read_parameters_file(self.params_file or config_dir() / "controllers.yaml"), kinds,
            unit_field_limits(scenario.case, scenario.dynamics, scenario.machine_model,
                              scenario.load_scale)))
        self.pacing = Pacing(scenario.dt_control / self.realtime_factor)
        self.machines = MachineId.all(self.m)
        self.sensors = MeasurementModel(scenario.measurement, self.sim.dyn.mva)
        # each sample tagged with its machine's key (a controller answers only those)
        self.encoder = MeasurementEncoder(self.sim.machine_buses, self.keys)
        self.signers = self.encoder.signers
        self.measurement_msgs = measurement_messages(self.sim.machine_buses, self.keys.run_id)
        self.command_decoders = [CommandDecoder() for _ in self.machines]
        # this step's samples, to re-send: CDR images made when needed, or message objects
        self.sent: OutgoingSample | list[MachineMeasurement] = []
        self.resent_total = 0
        self.recorded_step = -1
        self.events_published = 0
        self.wall_start = time.monotonic()
        self.step_wall_ms = 0.0
        self.recording = self._open_recording(scenario)
        trace = str(self.declare_parameter("trace", "").value)  # spm_runtime.step_trace
        self.trace = StepTrace(Path(trace), self.wall_start) if trace else None
        # per-command and per-step warnings, at most one line per 2 s each
        self.said_refused = Throttle(self.get_logger(), 2.0)
        self.said_missed = Throttle(self.get_logger(), 2.0)
        self.loop = make_loop(loop_kind)
        self._create_interfaces()
        self.get_logger().info(
            f"scenario {scenario.name}: {self.m} machines, {self.sim.case.n_bus} buses, "
            f"h={scenario.h:g} s, dt_control={scenario.dt_control:g} s, t_end={scenario.t_end:g} s,"
            f" mode={self.mode}, wire {self.wire}, {loop_kind} loop; "
            f"{describe(scenario.measurement)}; run {self.keys.run_label}"
            + (f", recording to {self.recording.writer.path}" if self.recording else "")
            + (f", live at {self.recording.writer.live.address.url}"
               if self.recording and self.recording.writer.live else ""))

    # --- set-up ----------------------------------------------------------------------------
    def _choice(self, name: str, default: str, options: tuple[str, ...]) -> str:
        value = self.declare_parameter(name, default).value
        if value not in options:
            raise ValueError(f"parameter {name} must be one of {options}, got {value!r}")
        return value

    def _positive(self, name: str, default: float) -> float:
        value = float(self.declare_parameter(name, float(default)).value)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"parameter {name} must be > 0, got {value!r}")
        return value

    def _open_recording(self, scenario) -> RunRecording | None:
        """In-process recording when ``record`` names a file (metadata as the recorder's)."""
        output = str(self.declare_parameter("record", "").value)
        kind = self.controller_kind
        params_file = self.params_file
        overrides = str(self.declare_parameter("run_overrides", "{}").value)
        # served live (spm_runtime.live): the recording's messages, so only with one
        live_port = int(self.declare_parameter("live_port", OFF).value)
        live_host = str(self.declare_parameter("live_host", DEFAULT_HOST).value)
        if not output:
            if live_port != OFF:
                raise ValueError("live_port serves the recording's messages: set record too")
            return None
        metadata = run_metadata(scenario.name, scenario.source, kind, params_file, overrides,
                                self.keys.run_label)
        compression = REALTIME_COMPRESSION if self.mode == "realtime" else "zstd"
        return RunRecording(Path(output), metadata, self.m, start_feed(live_host, live_port),
                            compression)

    def _create_interfaces(self) -> None:
        raw = self.wire == "bytes"
        measurement_qos, command_qos = lockstep_profiles(self.lockstep_reliable)
        self.clock_pub = self.create_publisher(Clock, interface.CLOCK, CLOCK_QOS)
        self.snapshot_pub = self.create_publisher(SystemSnapshot, interface.SNAPSHOT,
                                                  SNAPSHOT_QOS)
        self.snapshot_look = SubscriberLook(self.snapshot_pub)
        self.events_pub = self.create_publisher(ScenarioEvent, interface.EVENTS, EVENTS_QOS)
        self.status_pub = self.create_publisher(SimulatorStatus, interface.STATUS, STATUS_QOS)
        # routes: in a composed process, straight to the machine's controller node
        self.measurement_routes = [Route(
            self.create_publisher(MachineMeasurement, machine.measurement_topic,
                                  measurement_qos)) for machine in self.machines]
        self.routes = list(self.measurement_routes)  # and a composed process's controllers'
        self.operating_point_sent = np.zeros(self.m, dtype=bool)
        self.operating_point_pubs = [
            self.create_publisher(MachineMeasurement, machine.operating_point_topic,
                                  profile(interface.OPERATING_POINT_QOS))
            for machine in self.machines]
        for machine in self.machines:
            handler = ((lambda data, m=machine: self.on_command_bytes(m, data)) if raw else
                       (lambda msg, m=machine: self.on_command(m, msg)))
            self.create_subscription(ExcitationCommand, machine.command_topic, handler,
                                     command_qos, raw=raw)
        if self.wait_for_recorder:
            self.create_subscription(Bool, interface.RECORDER_READY, self.on_recorder_ready,
                                     STATUS_QOS)
        self.loop.add_node(self)  # the subscriptions so far; not the status listener's
        self.status_listener = StatusListener(self, self.machines, self.keys.run_id) \
            if self.recording else None

    def on_recorder_ready(self, msg: Bool) -> None:
        self.recorder_ready = bool(msg.data)

    def everyone_ready(self) -> bool:
        if self.status_pub.get_subscription_count() < self.status_subscribers:
            return False
        if self.wait_for_recorder and not (self.recorder_ready
                                           and self.snapshot_pub.get_subscription_count() > 0):
            return False
        return not self.expect_commands or self.board.all_answered

    # --- commands ---------------------------------------------------------------------------
    def on_command_bytes(self, machine: MachineId, data: bytes) -> None:
        """A command as CDR bytes (raw subscription), through the link filters."""
        self.links.pass_message("command", machine.position, self.sim.step_index,
                                lambda: self.take_command_bytes(machine, data))

    def take_command_bytes(self, machine: MachineId, data: bytes) -> None:
        if self.recording is not None:
            self.recording.write_command(machine.position, data)
        try:
            fields = self.command_decoders[machine.position].decode(data)
        except (ValueError, struct.error, SchemaError):
            self.refuse(machine, f"refused a malformed command on {machine.command_topic}")
            return
        self.take_command(machine, *fields)

    def on_command(self, machine: MachineId, msg: ExcitationCommand) -> None:
        """A command as a message object (wire "messages"), through the link filters."""
        self.links.pass_message("command", machine.position, self.sim.step_index,
                                lambda: self.take_command_message(machine, msg))

    def take_command_message(self, machine: MachineId, msg: ExcitationCommand) -> None:
        if self.recording is not None:
            self.recording.write_command(machine.position, serialize_message(msg))
        self.take_command(machine, *command_fields(msg))

    def on_own_command(self, machine: MachineId, command: OwnCommand) -> None:
        """A command handed over by this machine's controller node of this process (composed
        runs' direct routes: spm_runtime.routes), through the link filters."""
        self.links.pass_message("command", machine.position, self.sim.step_index,
                                lambda: self.take_own_command(machine, command))

    def take_own_command(self, machine: MachineId, command: OwnCommand) -> None:
        step, u, status, image = command
        if self.recording is not None:  # the bytes it would have published: recorded alike
            self.recording.write_command(machine.position, image())
        self.apply(machine, self.gate.admit_own(machine.position, self.sim.step_index, step, u,
                                                status))

    def take_command(self, machine: MachineId, index: int, step: int, u: float, status: int,
                     run_id: bytes, tag: bytes) -> None:
        """Command received on this machine's topic: taken only when the gate admits it (the
        genuine controller's, for this step, first copy; u within the plant's limit)."""
        self.apply(machine, self.gate.admit(machine.position, self.sim.step_index, index, step,
                                            u, status, run_id, tag))

    def apply(self, machine: MachineId, admission: Admission) -> None:
        """What the gate's verdict on a command means for this step's input."""
        if not self.board.take(machine.position, admission, self.mode == "realtime"):
            self.refuse(machine, admission.reason)

    def refuse(self, machine: MachineId, why: str) -> None:
        self.board.rejected_now.append(machine)
        self.said_refused.warning(why)

    # --- publishing ------------------------------------------------------------------------
    def publish_sample(self) -> None:
        """/clock (every clock_every-th sample) and every machine's measurement."""
        if self.sim.step_index % self.clock_every == 0:
            self.publish_recorded(self.clock_pub, interface.CLOCK,
                                  Clock(clock=sim_time(self.sim.t)))
        sample = self.sensors.apply(self.sim.measurements())  # the same call as in-process
        meas = sample.measurements
        if self.wire == "bytes":
            self.sent = OutgoingSample(self.encoder, meas)
        else:
            fill_measurements(self.measurement_msgs, meas, self.signers)
            self.sent = list(self.measurement_msgs)
        delivered = np.flatnonzero(sample.delivered)
        sent_ns = time.time_ns()
        for j in delivered:
            self.send(j)
        self.record_sample(meas.step, delivered, sent_ns)
        self.publish_operating_points(sample.delivered)
        self.board.skip(np.flatnonzero(~sample.delivered))

    def record_sample(self, step: int, delivered: np.ndarray, sent_ns: int) -> None:
        """The samples as sent (logged at the time they were; once: step 0 is sent again when
        the run starts), and the controllers' status taken meanwhile (54 every 10 steps).
        After the sends, so that the controllers compute while the file takes them."""
        if self.recording is None:
            return
        if self.recorded_step != step:
            self.recorded_step = step
            for j in delivered:
                data = self.sent[j]
                self.recording.write_measurement(j, data if isinstance(data, bytes)
                                                 else serialize_message(data), sent_ns)
        if self.status_listener is not None:
            self.status_listener.drain(self.recording)
        if self.mode != "realtime":  # realtime: in the wait for the tick (wait_for_tick)
            self.recording.flush_if_full()  # while the controllers compute

    def send(self, j: int) -> None:
        """Machine j's sample of this step, through the link filters: on a direct route the
        values, else its bytes or message object."""
        sent, route = self.sent, self.measurement_routes[j]
        if isinstance(sent, OutgoingSample):
            def deliver() -> None:
                route.send(lambda: sent.local(j), lambda: sent[j])
        else:
            def deliver() -> None:
                route.publish(sent[j])
        self.links.pass_message("measurement", j, self.sim.step_index, deliver)

    def publish_operating_points(self, delivered: np.ndarray) -> None:
        """Each machine's first delivered sample (step 0 unless the sensors dropped it: the
        sample its controller takes as its equilibrium), once, latched: a controller that
        joins later (restarted) takes its equilibrium from it."""
        for j in np.flatnonzero(delivered & ~self.operating_point_sent):
            data = self.sent[j]
            if self.recording is not None:
                self.recording.write(self.machines[j].operating_point_topic, data if isinstance(
                    data, bytes) else serialize_message(data))
            self.operating_point_pubs[j].publish(data)
            self.operating_point_sent[j] = True

    def resend_unanswered(self, awaited_only: bool = False) -> None:
        """This step's sample again to every machine that has not answered it (recorded
        once: the bytes are the same); awaited_only: not to the lost ones (they get each
        new step's sample, and are re-admitted when they answer one)."""
        machines = self.board.awaited_unanswered() if awaited_only else \
            np.flatnonzero(~self.board.answered)
        for j in machines:
            self.send(j)
            self.resent_total += 1

    def publish_recorded(self, pub, topic: str, msg) -> None:
        """Publish a message object or CDR bytes; a message object is serialized once when
        it is also recorded."""
        if self.recording is None:
            pub.publish(msg)
            return
        data = msg if isinstance(msg, bytes) else serialize_message(msg)
        self.recording.write(topic, data)
        pub.publish(data)

    def publish_snapshot(self) -> None:
        """The step's snapshot, to the recording, and published unless nobody would get it:
        no recorder process awaited and no subscriber at the last look
        (spm_runtime.routes.RECHECK_S). The topic is volatile, so a reader that matches later
        cannot tell; an unread snapshot cost ~250 µs of the simulator's CPU per step in a run
        with 54 controller processes, between the last command and the DAE advance
        (scripts/phase_account.py)."""
        read = self.wait_for_recorder or self.snapshot_look.subscribers() > 0
        if self.recording is None and not read:
            return
        data = snapshot_bytes(self.sim.snapshot(), self.board.u_applied, self.sim.machine_buses,
                              self.keys.run_id)
        if self.recording is not None:
            self.recording.write(interface.SNAPSHOT, data)
        if read:  # recorded and unread: 6 kB through the middleware for nobody
            self.snapshot_pub.publish(data)

    def publish_reports(self) -> None:
        """Refused commands and clamped inputs since the last call, as /grid/events."""
        for kind, j, text in self.gate.take_reports():
            msg = report_message(kind, self.sim.machine_buses[j], text, self.sim.t,
                                 self.keys.run_id)
            self.publish_recorded(self.events_pub, interface.EVENTS, msg)

    def open_step(self) -> None:
        self.board.open_step()
        self.gate.open_step()

    def publish_new_events(self) -> None:
        for t, ev in self.sim.applied_events[self.events_published:]:
            msg = event_message(event_record(t, ev, self.sim.machine_buses), self.keys.run_id)
            self.publish_recorded(self.events_pub, interface.EVENTS, msg)
            self.get_logger().info(f"event: {msg.description}")
        self.events_published = len(self.sim.applied_events)

    def publish_status(self, state: int, message: str = "", missed: list[int] | None = None,
                       ready: int | None = None) -> None:
        elapsed = time.monotonic() - self.wall_start
        status = message_encoder(interface.STATUS_TYPE)({
            **stamp_fields(self.sim.t), RUN_ID: self.keys.run_id, "state": state,
            "step": self.sim.step_index,
            "machines_total": self.m,
            "machines_ready": int(self.board.answered.sum()) if ready is None else ready,
            "missed_deadlines": self.board.missed_total,
            "missed_now": wire_indices(missed or []),
            "rejected_now": sorted({int(m) for m in self.board.rejected_now}),
            "intrusions": self.gate.intrusions,
            "intruded_now": wire_indices(self.gate.intruded_now),
            "clamped": self.gate.clamped,
            "clamped_now": wire_indices(sorted(set(self.gate.clamped_now))),
            "step_wall_ms": self.step_wall_ms,
            "real_time_factor": self.sim.t / elapsed if elapsed > 0 else 0.0,
            **self.pacing.status_fields(final=state not in (SimulatorStatus.STATE_RUNNING,
                                                             SimulatorStatus.STATE_WAITING)),
            "message": message})
        self.publish_recorded(self.status_pub, interface.STATUS, status)

    def host(self, nodes: list[Node]) -> None:
        """Spin these nodes of the same process in the simulator's loop (composed mode: what
        reaches them through DDS; the lockstep's own messages take spm_runtime.routes)."""
        for node in nodes:
            self.loop.add_node(node)

    # --- the loop --------------------------------------------------------------------------
    def spin_until(self, wall_deadline: float, done=lambda: False) -> None:
        while rclpy.ok() and not done():
            remaining = wall_deadline - time.monotonic()
            if remaining <= 0:
                return
            self.loop.spin_once(timeout_sec=self.links.wait_bound(min(remaining, 0.05)))
            self.links.release()  # the held messages now due

    def handshake(self) -> bool:
        """Re-send the step-0 sample until every controller has answered it (and the recorder,
        when there is one, has matched every topic)."""
        self.open_step()
        give_up = time.monotonic() + self.handshake_timeout_s
        last_report = -1
        self.publish_sample()
        while rclpy.ok() and time.monotonic() < give_up:
            self.spin_until(time.monotonic() + self.resend_s, self.everyone_ready)
            ready = int(self.board.answered.sum())
            if ready != last_report:
                self.get_logger().info(f"handshake: {ready}/{self.m} controllers ready")
                self.publish_status(SimulatorStatus.STATE_WAITING, "handshake")
                last_report = ready
            self.publish_reports()
            if self.everyone_ready():
                self.resent_total = 0
                for route in self.routes:  # observers matched meanwhile get the first message
                    route.recheck()
                self.snapshot_look.recheck()
                return True
            self.resend_unanswered()
        missing = wire_indices(np.flatnonzero(~self.board.answered))
        recorder = " recorder not ready;" if self.wait_for_recorder and not self.recorder_ready \
            else ""
        watchers = self.status_pub.get_subscription_count()
        if watchers < self.status_subscribers:
            recorder += f" {watchers}/{self.status_subscribers} status subscribers matched;"
        self.get_logger().error(f"handshake timed out;{recorder} no answer from machines "
                                f"{missing}")
        return False

    def collect_commands(self) -> None:
        """Lockstep: until every machine answered (re-sending to the late ones) or the
        deadline; a lost controller is not waited for (CommandBoard.lost). Realtime: until
        the end of the period, without re-sends (a lost sample is a missed deadline, as on a
        real network; a re-send under load only doubles the work); a step that starts late
        (the plant behind the wall clock: an overrun, counted) still gives the controllers
        half a period to answer."""
        if not self.expect_commands:  # plant alone: u = 0 for every machine
            self.board.answered[:] = True
            return
        now = time.monotonic()
        period_end = 0.0
        if self.mode == "lockstep":
            deadline, every = now + self.deadline_s, self.resend_after_s
        else:
            period_end = self.wall_start + self.pacing.period_s * (self.sim.step_index + 1)
            deadline = max(period_end, now + self.pacing.period_s / 2)
            every = math.inf
        answered = lambda: self.board.awaited_answered  # noqa: E731  (not the lost ones)
        while not answered() and rclpy.ok():
            now = time.monotonic()
            if now >= deadline:
                break
            self.spin_until(min(deadline, now + every), answered)
            if not answered() and time.monotonic() < deadline:
                self.resend_unanswered(awaited_only=True)
        if self.mode == "realtime" and not self.board.all_answered:  # a lost controller may
            # still answer until the period's end; a step that overran still takes what came
            # in (late answers, held messages now due)
            self.spin_until(max(period_end, time.monotonic() + TAKE_PASS_S))

    def wait_for_tick(self) -> None:
        """Realtime: until this step's sample is due (wall_start + k periods), taking what
        comes meanwhile for the step before (as its answers are all in, only late copies and
        held messages). The step before closed and the plant advanced as soon as its answers
        were in, in its period's slack, so the sample goes out on its tick and the controllers
        have the whole period to answer it; a step that starts late is counted."""
        if self.recording is not None:  # in the period's slack, not the controllers' time;
            # every step: nine steps' batch took 2 ms, 5-8 ms with a Zstd chunk to compress
            began = time.perf_counter()
            self.recording.flush()
            if self.trace is not None:
                self.trace.flushed(time.perf_counter() - began)
        due = self.wall_start + self.pacing.period_s * self.sim.step_index
        self.spin_until(max(due - TICK_SLEEP_S, time.monotonic() + TAKE_PASS_S))
        rest = due - time.monotonic()
        if rest > 0:  # what comes meanwhile is taken in the step (collect_commands)
            time.sleep(rest)
        self.pacing.started(max(0.0, time.monotonic() - due))
        self.begin_trace(due)

    def begin_trace(self, due: float) -> None:
        if self.trace is not None:
            stats = self.sim.solver.stats
            self.trace.begin(self.sim.step_index, due, (stats.iterations, stats.factorizations))

    def trace_phase(self, name: str) -> None:
        if self.trace is not None:
            self.trace.phase(name)

    def end_trace(self) -> None:
        if self.trace is not None:
            stats = self.sim.solver.stats
            self.trace.end((stats.iterations, stats.factorizations))

    def step_once(self) -> list[int]:
        """Sample k: publish, collect, log; returns the machines (0-based) that missed."""
        self.publish_sample()
        self.trace_phase("publish")
        self.collect_commands()
        self.trace_phase("collect")
        missed, lost, rejoined = self.board.close_step()
        for machine in wire_indices(lost):
            self.get_logger().error(f"machine {machine}: controller lost (no answer for "
                                    f"{self.board.lost_after} steps); holding its input, not "
                                    "waiting for it until it answers")
        for machine in wire_indices(rejoined):
            self.get_logger().info(f"machine {machine}: controller answered again (rejoined)")
        if missed and self.expect_commands:
            self.said_missed.warning(
                f"step {self.sim.step_index}: {len(missed)} command(s) missed the deadline "
                f"({wire_indices(missed[:10])})")
        self.publish_snapshot()
        self.publish_reports()
        self.trace_phase("report")
        return missed

    def run(self) -> int:
        if not self.handshake():  # both modes start with every controller ready
            self.publish_status(SimulatorStatus.STATE_ERROR, "handshake timed out")
            return EXIT_HANDSHAKE
        self.board.close_step()  # step 0's answers are in; start the clock now
        self.board.missed_total = 0
        if self.os_options.any:  # the middleware's threads exist by now and stay as they are
            granted = realtime_os.apply(self.os_options)
            self.get_logger().info(f"loop thread: {', '.join(granted) or 'nothing granted'}")
        self.wall_start = time.monotonic()
        if self.trace is not None:
            self.trace.restart(self.wall_start)
        self.get_logger().info("running")
        while rclpy.ok():
            if self.mode == "realtime":
                self.wait_for_tick()
                if self.pacing.exceeds(self.max_lag_s):
                    return self.fell_behind()
            else:
                self.begin_trace(time.monotonic())
            t0 = time.perf_counter()
            self.open_step()
            missed = self.step_once()
            if self.sim.done:
                self.publish_status(SimulatorStatus.STATE_DONE, self.done_message(), missed)
                self.end_trace()
                self.get_logger().info(self.summary())
                return EXIT_OK
            try:
                self.sim.advance(self.board.u_applied)
            except SimulationDiverged as exc:
                self.publish_new_events()
                self.publish_status(SimulatorStatus.STATE_DIVERGED, str(exc), missed)
                self.get_logger().error(str(exc))
                return EXIT_DIVERGED
            self.publish_new_events()
            self.trace_phase("advance")
            self.step_wall_ms = (time.perf_counter() - t0) * 1e3
            self.publish_status(SimulatorStatus.STATE_RUNNING, "", missed)
            self.trace_phase("status")
            self.end_trace()
        self.publish_status(SimulatorStatus.STATE_ERROR, "interrupted")
        return EXIT_INTERRUPTED

    def fell_behind(self) -> int:
        """Realtime with max_lag_s: the step about to start is later than that; the run ends
        here (its recording closed as at any end)."""
        lag_ms = self.pacing.lags_s[-1] * 1e3
        text = (f"fell behind real time: step {self.sim.step_index} started {lag_ms:.1f} ms "
                f"after its tick, more than max_lag_s = {self.max_lag_s * 1e3:.1f} ms; "
                f"{self.pacing.summary()}")
        self.publish_status(SimulatorStatus.STATE_ERROR, text)
        self.get_logger().error(text)
        return EXIT_REALTIME_LOST

    def done_message(self) -> str:
        text = (f"horizon reached; {self.resent_total} samples re-sent; "
                f"{self.gate.intrusions} commands refused as not genuine, "
                f"{self.gate.clamped} clamped to the plant's limit")
        return text + (f"; {self.pacing.summary()}" if self.mode == "realtime" else "")

    def wait_until_delivered(self, budget_s: float = 10.0) -> None:
        """Before the writers go away, let every reader (recorder, launcher) acknowledge
        everything: a reliable reader that lost a datagram still needs its repair."""
        deadline = time.monotonic() + budget_s
        pubs = [self.snapshot_pub, self.status_pub, self.events_pub]
        if self.lockstep_reliable:
            pubs += [route.publisher for route in self.measurement_routes]
        for pub in pubs:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not pub.wait_for_all_acked(Duration(seconds=remaining)):
                self.get_logger().warning(
                    f"{pub.topic_name}: not every sample acknowledged by its readers")
                return
        self.spin_until(time.monotonic() + 0.2)

    def close(self) -> None:
        """Close the recording (summary and footer written)."""
        if self.status_listener is not None:
            self.status_listener.stop()
            self.status_listener.drain(self.recording)
            if self.status_listener.run_filter.total:
                self.get_logger().warning(f"controller statuses and reports: "
                                          f"{self.status_listener.run_filter.summary()}")
            self.status_listener = None
        if self.trace is not None:
            self.get_logger().info(f"step trace: {self.trace.write()}")
            self.trace = None
        if self.recording is not None:
            if self.links.active:  # what the link filters did (spm_runtime.links)
                for name, data, media_type in self.links.attachments():
                    self.recording.writer.attach(name, data, media_type)
            self.recording.close()
            self.get_logger().info(f"closed {self.recording.writer.path}: "
                                   f"{self.recording.writer.messages} messages")
            if self.recording.writer.live is not None:
                self.get_logger().info(self.recording.writer.live.summary())
            self.recording = None

    def summary(self) -> str:
        wall = time.monotonic() - self.wall_start
        steps = self.sim.step_index
        return (f"done: {steps} steps, t={self.sim.t:g} s, wall {wall:.2f} s "
                f"({steps / wall if wall else 0:.1f} steps/s, real-time factor "
                f"{self.sim.t / wall if wall else 0:.2f}), missed deadlines "
                f"{self.board.missed_total}, intrusions {self.gate.intrusions}, clamped "
                f"{self.gate.clamped}, {self.links.summary()}, {self.done_message()}")


CONFIG_ERRORS = (ScenarioError, ValueError, FileNotFoundError)


def run_to_end(node: SimulatorNode) -> int:
    """Run the scenario and let every reader take the last samples; the exit code."""
    try:
        code = node.run()
        node.wait_until_delivered()
    except (KeyboardInterrupt, ExternalShutdownException):
        code = EXIT_INTERRUPTED
    finally:
        node.close()
    return code


def main(args: list[str] | None = None) -> int:
    """Entry point of `ros2 run spm_aec simulator`; exit code says how the run ended."""
    rclpy.init(args=args)
    install_sigterm_as_shutdown()
    try:
        node = SimulatorNode()
    except CONFIG_ERRORS as exc:
        rclpy.logging.get_logger("simulator").error(f"bad configuration: {exc}")
        rclpy.try_shutdown()
        return EXIT_CONFIG
    try:
        return run_to_end(node)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
