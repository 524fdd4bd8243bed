"""ROS 2 controller node: one machine's excitation controller of any kind (aec_node.kinds:
aec | rnc | none | an installed package's, e.g. ``-p kind:=pss``).

A thin adapter around aec_node.controllers: parameters in, ExcitationCommand out. It
subscribes to its own machine's measurement topic only and publishes its own command (and a
diagnostic status): the paper's local-information property, checked on the live graph by
test/test_runtime.py (test_local_information_graph_intruder_refused_and_ctrl_c_...).

    ros2 run spm_aec controller --ros-args -r __ns:=/machine_07 -p machine_index:=7 \
        --params-file config/controllers.yaml -p use_sim_time:=true
"""

from __future__ import annotations

import functools
import logging
import math
import os
import struct
import sys
from collections.abc import Callable
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.subscription import Subscription
from rclpy.utilities import remove_ros_args
from spm_msgs.msg import ControllerStatus, ExcitationCommand, MachineMeasurement, ScenarioEvent

from aec_node.base import LocalController, LocalMachineParams
from aec_node.controllers import local_machine_params, make_controller
from aec_node.settings import flatten_settings, section_defaults, settings_from_dict
from spm_runtime.auth import KEY_FILE_PARAMETER, read_key_file
from spm_runtime.qos import (
    EVENTS_QOS,
    STATUS_QOS,
    controller_measurement_profile,
    lockstep_profiles,
    profile,
)
from spm_runtime.routes import Route
from spm_runtime.sample_gate import ReceivedSample, SampleGate
from spm_runtime.spin import (
    SLICE_S,
    CallbackLoop,
    TakeLoop,
    install_sigterm_as_shutdown,
    spin_until_shutdown,
)
from spm_runtime.throttle import Throttle
from spm_runtime.wire import (
    RUN_ID,
    WIRES,
    CommandEncoder,
    MeasurementDecoder,
    OwnCommand,
    command_message,
    local_measurement,
    message_encoder,
    report_message,
    stamp_fields,
)
from spm_sim import interface
from spm_sim.interface import CONTROLLER_NODE, CONTROLLER_STATUS_TYPE, MachineId, stamp_parts
from spm_sim.measurement import LocalMeasurement
from spm_sim.scenario import Scenario, load_scenario

MACHINE_PREFIX = "machine."  # the machine's own nominal parameters, system base
JOIN_WAIT_SAMPLES = 50  # a late joiner waits this many samples for the run's operating point
DEFAULT_SCENARIO = "s2_fault_bus1"
SAID_EVERY_S = 5.0  # the shortest interval between two lines of one per-sample warning


@functools.cache
def scenario_for(reference: str) -> Scenario:
    """The scenario a node takes its own machine's data from (cached: composed mode builds
    every node from one load)."""
    return load_scenario(reference)


class ControllerNode(Node):
    """One machine's controller, configured entirely by ROS parameters."""

    def __init__(self, lean: bool = False, **node_kwargs: Any) -> None:
        """lean: no /rosout, parameter-event or parameter-service endpoints (launched
        controllers; fewer endpoints for 56 participants to discover)."""
        if lean:
            node_kwargs.update(enable_rosout=False, start_parameter_services=False)
        node_kwargs.setdefault("start_parameter_services", True)
        super().__init__(CONTROLLER_NODE, **node_kwargs)
        if lean:  # rclpy always creates it; nothing here ever changes a parameter at run time
            self.destroy_publisher(self._parameter_event_publisher)
            self._parameter_event_publisher = None
        self.machine = self._declare_machine()
        # the run's keys (spm_runtime.auth): commands are tagged with this machine's key, and
        # only samples with this run's id and a valid tag of that key are answered
        self.keys = read_key_file(self.declare_parameter(KEY_FILE_PARAMETER, "").value)
        self.signer = self.keys.signer(self.machine)
        self.sample_gate = SampleGate(self.signer, self.machine)
        self.events_pub = None  # made at the first report: no endpoint for a run without any
        settings = self._declare_settings()
        dt = self.declare_parameter("dt_control", 0.01).value
        self.status_every = max(1, int(self.declare_parameter("status_every", 10).value))
        # each machine at its own phase: the 54 statuses of a run spread over the steps
        # instead of coming in one step
        self.status_phase = self.machine.position % self.status_every
        wire = self.declare_parameter("wire", "bytes").value
        if wire not in WIRES:
            raise ValueError(f"parameter wire must be one of {WIRES}, got {wire!r}")
        reliable = bool(self.declare_parameter("lockstep_reliable", False).value)
        _, command_qos = lockstep_profiles(reliable)
        measurement_qos = controller_measurement_profile(reliable)  # the newest sample only
        params = self._machine_params()
        self.controller: LocalController = make_controller(settings.kind, params, settings, dt)
        self.kind = settings.kind
        self.wrong_index = 0
        self.stale = 0  # samples ignored as older than the last one answered
        self.last_t = 0.0  # the last genuine sample's time (the reports' stamp)
        # per-sample warnings, at most one line per 5 s each (spm_runtime.throttle)
        logger = self.get_logger()
        self.said_malformed, self.said_refused, self.said_stale, self.said_wrong_index = (
            Throttle(logger, SAID_EVERY_S) for _ in range(4))
        self.estimator_state = 0  # ControllerStatus.ESTIMATOR_*
        self.last_status_step: int | None = None
        self.bus = 0  # the machine's bus, from its genuine samples (the reports' bus)
        machine = self.machine
        self.wire = wire
        raw = wire == "bytes"
        # routes: in a composed process, straight to the simulator's node (spm_runtime.routes)
        self.command_route = Route(self.create_publisher(
            ExcitationCommand, machine.command_topic, command_qos))
        self.status_route = Route(self.create_publisher(
            ControllerStatus, machine.controller_status_topic, STATUS_QOS))
        self.decoder = MeasurementDecoder()
        self.encoder = CommandEncoder(machine, self.kind, self.get_fully_qualified_name(),
                                      self.signer)
        self.create_subscription(MachineMeasurement, machine.measurement_topic,
                                 self.on_bytes if raw else self.on_measurement,
                                 measurement_qos, raw=raw)
        # the run's operating point (latched): the equilibrium of a controller that joins a
        # run after its step 0 (restarted), instead of a mid-transient sample
        self.operating_point: LocalMeasurement | None = None
        self.joined = not self.controller.needs_equilibrium or \
            settings.equilibrium.source != "first_sample" or settings.equilibrium.samples > 1
        self.join_waits = 0
        self.operating_point_sub = self.create_subscription(
            MachineMeasurement, machine.operating_point_topic, self.on_operating_point,
            profile(interface.OPERATING_POINT_QOS), raw=True)
        # set by the wait-set loop that serves this node (spm_runtime.spin.TakeLoop.add_node):
        # once joined, the operating point's subscription is left out of its waits
        self.stop_waiting_on: Callable[[Subscription], None] | None = None
        self.get_logger().info(
            f"machine {machine}: {self.kind} controller, dt={dt:g} s, "
            f"x'_d={params.x_d_p:.4g} pu (system base), wire {wire}{', lean' if lean else ''}"
            f", run {self.keys.run_label}")

    # --- parameters ----------------------------------------------------------------------
    def _declare_machine(self) -> MachineId:
        j = self.declare_parameter("machine_index", 0).value
        n = self.declare_parameter("n_machines", 0).value
        try:
            machine = MachineId(j)
            return machine.check(n) if n else machine
        except (ValueError, TypeError):
            upper = f"..{n}" if n else ""
            raise ValueError(f"parameter machine_index must be an integer in 1{upper}, "
                             f"got {j!r}") from None

    def _declare_settings(self):
        """Every tunable as a ROS parameter: the built-in groups, and a plug-in kind's own
        section (``pss.k``), declared once the kind is known."""
        values = {}
        for name, default in flatten_settings().items():
            values[name] = self.declare_parameter(name, default).value
        for name, default in section_defaults(values["kind"]).items():
            values[name] = self.declare_parameter(name, default).value
        return settings_from_dict(values)

    def _machine_params(self) -> LocalMachineParams:
        """Own nominal parameters: given as machine.* parameters, else the scenario's row."""
        given = {}
        for name in LocalMachineParams.NAMES:
            value = self.declare_parameter(MACHINE_PREFIX + name, math.nan).value
            if math.isfinite(value):
                given[name] = value
        scenario = self.declare_parameter("scenario", DEFAULT_SCENARIO).value
        if set(given) >= {"x_d_p", "x_q_p"}:
            return LocalMachineParams.from_dict(given)
        own = local_machine_params(scenario_for(scenario), self.machine)
        return LocalMachineParams.from_dict({**own.to_dict(), **given})

    # --- one sample ----------------------------------------------------------------------
    def on_bytes(self, data: bytes) -> None:
        """A measurement as CDR bytes (raw subscription): answered with CDR bytes when it is
        genuine."""
        try:
            sample = self.decoder.decode(data)
        except (ValueError, KeyError, struct.error) as exc:
            self.said_malformed.warning(f"ignored a malformed measurement ({exc})")
            return
        if self._genuine(sample):
            self.on_sample((sample.measurement, sample.run_id))

    def _genuine(self, sample: ReceivedSample, what: str = "measurement") -> bool:
        """The first check of a sample from the wire: this run's, validly tagged, no replay
        (spm_runtime.sample_gate); a refused one is counted, reported and not answered."""
        last_step = self.controller.last_step if what == "measurement" else None
        why = self.sample_gate.refusal(sample, last_step, what)
        if why is None:
            return True
        self.said_refused.warning(f"{why} ({self.sample_gate.intrusions} refused so far)")
        self._publish_reports()
        return False

    def _publish_reports(self) -> None:
        for text in self.sample_gate.take_reports():
            if self.events_pub is None:
                self.events_pub = self.create_publisher(ScenarioEvent, interface.EVENTS,
                                                        EVENTS_QOS)
            self.events_pub.publish(report_message(
                interface.EVENT_MEASUREMENT_INTRUSION, self.bus, text, self.last_t,
                self.keys.run_id))

    def on_sample(self, sample: tuple[LocalMeasurement, bytes]) -> None:
        """A genuine measurement and the run id it carries, decoded and checked, or handed
        over by the simulator node of this process (a direct route: no wire to forge it on):
        the command goes back the same way, as the simulator's gate reads it (OwnCommand) or
        as CDR bytes."""
        m, run_id = sample
        if not self._is_mine(m, run_id):
            return
        u, status = self.controller.update(m)  # a repeated step: the cached answer
        rejected = self.controller.rejected_inputs

        def image() -> bytes:
            sec, nanosec = stamp_parts(m.t)
            return self.encoder.encode(sec=sec, nanosec=nanosec, step=m.step, u=u,
                                       status=status, rejected_inputs=rejected)

        self.command_route.send(lambda: OwnCommand(m.step, u, status, image), image)
        self._maybe_status(m)

    def on_measurement(self, msg: MachineMeasurement) -> None:
        """A measurement as a message object (wire "messages")."""
        sample = local_measurement(msg)
        if not self._genuine(sample):
            return
        m = sample.measurement
        if not self._is_mine(m, sample.run_id):
            return
        u, status = self.controller.update(m)
        self.command_route.publish(command_message(
            self.signer, self.machine, msg.header.stamp, msg.step, u, status, self.kind,
            self.get_fully_qualified_name(), self.controller.rejected_inputs))
        self._maybe_status(m)

    def on_operating_point(self, data: bytes) -> None:
        """The run's operating point, taken only when genuine (it is the equilibrium of a
        controller that joins late: a forged one would set its whole law off)."""
        try:
            sample = self.decoder.decode(data)
        except (ValueError, KeyError, struct.error):
            return
        if self._genuine(sample, "operating point") and \
                sample.measurement.machine_index == self.machine:
            self.operating_point = sample.measurement

    def _join(self, m: LocalMeasurement) -> bool:
        """Whether to answer m. With equilibrium.source first_sample (one sample), the
        equilibrium is the machine's first sample of the run: a controller that starts at
        step 0 has it; one whose first sample is later (restarted, or its step 0 dropped by
        the sensors) takes the run's operating point (the simulator's copy of that first
        sample), waiting up to JOIN_WAIT_SAMPLES samples for it, else its own first sample
        (said). An average of several samples is taken from the run as it comes."""
        if self.joined or m.step == 0:
            if self.stop_waiting_on is not None:
                self._stop_waiting_for_operating_point()
            self.joined = True
            return True
        if self.operating_point is None and self.join_waits < JOIN_WAIT_SAMPLES:
            self.join_waits += 1
            return False
        self.joined = True
        if self.stop_waiting_on is not None:
            self._stop_waiting_for_operating_point()
        if self.operating_point is None:
            self.get_logger().warning(f"joined at step {m.step} without the run's operating "
                                      "point: equilibrium from this sample")
            return True
        self.controller.capture_equilibrium(self.operating_point)
        self.get_logger().info(f"joined the run at step {m.step}: equilibrium from the run's "
                               f"operating point (step {self.operating_point.step})")
        return True

    def _stop_waiting_for_operating_point(self) -> None:
        """Joined: the operating point is of no more use (its subscription stays, for the
        graph); once."""
        assert self.stop_waiting_on is not None
        self.stop_waiting_on(self.operating_point_sub)
        self.stop_waiting_on = None

    def _is_mine(self, m: LocalMeasurement, run_id: bytes) -> bool:
        if run_id != self.keys.run_id:  # decoded ones were checked; a direct route's simulator
            # with another run's key file than this node's is a misconfiguration
            self.said_refused.warning(f"ignored a sample of run {run_id.hex()[:8]}.. handed "
                                      "over directly: this node has another run's key file")
            return False
        if m.machine_index == self.machine:
            self.last_t, self.bus = m.t, m.bus
            if self.controller.is_stale(m.step):  # answered as new, it would move the state
                self.stale += 1
                self.said_stale.info(
                    f"ignored a late copy of step {m.step}'s sample ({self.stale} so far)")
                return False
            return self._join(m)
        self.wrong_index += 1
        self.said_wrong_index.warning(
            f"ignored a measurement for machine {m.machine_index} on machine "
            f"{self.machine}'s topic ({self.wrong_index} so far)")
        return False

    def _maybe_status(self, m: LocalMeasurement) -> None:
        """Every status_every-th step (at the machine's phase) and at once when the
        estimator's state changes, once per step (a re-sent sample does not repeat it)."""
        estimator_state = self.controller.estimator_state
        due = ((m.step - self.status_phase) % self.status_every == 0
               or estimator_state != self.estimator_state)
        self.estimator_state = estimator_state
        if due and m.step != self.last_status_step:
            self.last_status_step = m.step
            self.publish_status(m)

    def publish_status(self, m: LocalMeasurement) -> None:
        diag = self.controller.diagnostics()
        est = diag.get("estimator", {})
        self.status_route.publish(message_encoder(CONTROLLER_STATUS_TYPE)({
            **stamp_fields(m.t), RUN_ID: self.keys.run_id, "machine_index": self.machine,
            "controller_kind": self.kind, "last_step": m.step,
            "rejected_inputs": self.controller.rejected_inputs,
            "intrusions": self.sample_gate.intrusions,
            "estimates": diag.get("estimates", ()),
            "e_q_tilde": float(diag.get("e_q_tilde", math.nan)),
            "lyapunov_w": float(diag.get("lyapunov_w", math.nan)),
            "estimator_kind": str(est.get("kind", "")),
            "estimator_state": int(est.get("state", ControllerStatus.ESTIMATOR_NONE)),
            "e_q_prime_estimate": float(est.get("e_q_prime", diag.get("e_q_prime_used",
                                                                      math.nan))),
            "e_q_prime_std": float(est.get("e_q_prime_std", math.nan)),
            "estimator_outliers": int(est.get("outliers", 0)),
            "estimator_resets": int(est.get("resets", 0))}))


LEAN_FLAG = "--lean"  # before --ros-args; the launcher passes one of these two
NO_PARAMETER_SERVICES_FLAG = "--no-parameter-services"  # the previous design's only saving
CALLBACK_LOOP_FLAG = "--callback-loop"  # with LEAN_FLAG


def parameter_services_requested(args: list[str] | None) -> bool:
    flags = remove_ros_args(sys.argv if args is None else args)
    return LEAN_FLAG not in flags and NO_PARAMETER_SERVICES_FLAG not in flags


def lean_requested(args: list[str] | None) -> bool:
    """Whether the node runs lean: no parameter services, /rosout or parameter events, and
    the wait-set loop instead of the executor.

    Each rclpy node offers six parameter services (twelve DDS endpoints) plus /rosout and
    /parameter_events publishers. With 56 participants on one host, discovering endpoints is
    most of the start-up CPU, and a launched run never changes a controller's parameters
    while it runs (nor reads its log over DDS: each process logs to its own file).
    """
    return LEAN_FLAG in remove_ros_args(sys.argv if args is None else args)


def callback_loop_requested(args: list[str] | None) -> bool:
    """Whether a lean node's messages are handled in the middleware's threads
    (spm_runtime.spin.CallbackLoop) instead of a wait-set loop."""
    return CALLBACK_LOOP_FLAG in remove_ros_args(sys.argv if args is None else args)


def spin_lean(nodes: list[Node], callbacks: bool = False) -> None:
    """Serve the nodes' subscriptions until shutdown (Ctrl-C, SIGTERM): one wait set, or
    the middleware's callbacks."""
    install_sigterm_as_shutdown()
    loop: TakeLoop | CallbackLoop = CallbackLoop() if callbacks else TakeLoop()
    for node in nodes:
        loop.add_node(node)
    try:
        while rclpy.ok():
            loop.spin_once(timeout_sec=SLICE_S)
    finally:
        loop.shutdown()


def spin(nodes: list[Node], lean: bool, callbacks: bool = False) -> None:
    """Lean nodes have only subscriptions: the wait-set loop or the middleware's callbacks;
    others (parameter services, /clock) the executor."""
    if lean:
        spin_lean(nodes, callbacks)
    else:
        spin_until_shutdown(nodes)


def main(args: list[str] | None = None) -> int:
    """Entry point of `ros2 run spm_aec controller`."""
    rclpy.init(args=args)
    lean = lean_requested(args)
    try:
        node = ControllerNode(lean=lean,
                              start_parameter_services=parameter_services_requested(args))
    except (ValueError, TypeError) as exc:
        rclpy.logging.get_logger("controller").error(f"bad configuration: {exc}")
        rclpy.try_shutdown()
        return 2
    except KeyboardInterrupt:  # stopped while starting (the launcher stops a failed start-up)
        rclpy.try_shutdown()
        return 130
    try:
        spin([node], lean, callback_loop_requested(args))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if lean:
            exit_without_teardown(0)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def exit_without_teardown(code: int) -> None:
    """End a launched (lean) controller at the end of its run without destroying its DDS
    entities. Fast DDS 3.2.3 can deadlock destroying entities while many remote participants
    leave at once (docs/design.md: a controller that ignored SIGINT for 20 s at the end of a
    run), and the launcher stops all 54 together; the process's sockets go with it, and the
    launcher's DDS profile has no shared-memory transport, so nothing is left behind.
    `ros2 run` controllers (not lean) still shut down in full."""
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def composed_controllers(args: list[str] | None) -> list[ControllerNode]:
    """The controller nodes of a composed process, from its parameters: machines (list of
    1-based indices) plus everything a single controller takes; each node gets its own
    machine_index and namespace. Raises ValueError/TypeError on a bad configuration."""
    bootstrap = Node("controllers", automatically_declare_parameters_from_overrides=True)
    try:
        machines = [int(j) for j in bootstrap.get_parameter_or(
            "machines", Parameter("machines", value=[])).value]
        # kinds: each machine's kind, comma-separated in the order of machines (a mixed run);
        # else the shared parameter kind
        kinds = str(bootstrap.get_parameter_or("kinds", Parameter("kinds", value="")).value)
        shared = {p.name: p.value for p in bootstrap.get_parameters_by_prefix("").values()
                  if p.name not in ("machines", "machine_index", "use_sim_time", "kinds")}
        own_kinds = [[Parameter("kind", value=k)] for k in kinds.split(",")] if kinds else \
            [[] for _ in machines]
        if len(own_kinds) != len(machines):
            raise ValueError(f"parameter kinds gives {len(own_kinds)} kinds for "
                             f"{len(machines)} machines")
        use_sim_time = bootstrap.get_parameter_or(
            "use_sim_time", Parameter("use_sim_time", value=False)).value
        if not machines:
            raise ValueError("parameter machines (list of 1-based machine indices) is empty")
        lean = lean_requested(args)
        nodes: list[ControllerNode] = []
        try:
            for j, own_kind in zip(machines, own_kinds, strict=True):
                nodes.append(ControllerNode(
                    lean=lean, namespace=MachineId(j).namespace, use_global_arguments=False,
                    start_parameter_services=parameter_services_requested(args),
                    parameter_overrides=[Parameter(k, value=v) for k, v in shared.items()]
                    + [Parameter("machine_index", value=j),
                       Parameter("use_sim_time", value=use_sim_time), *own_kind]))
        except BaseException:
            for node in nodes:  # a later node's bad configuration: none stays half-built
                node.destroy_node()
            raise
        return nodes
    finally:
        bootstrap.destroy_node()


def main_composed(args: list[str] | None = None) -> int:
    """All controllers as nodes of one process (`ros2 run spm_aec controller_composed`)."""
    rclpy.init(args=args)
    try:
        nodes = composed_controllers(args)
    except (ValueError, TypeError) as exc:
        rclpy.logging.get_logger("controllers").error(f"bad configuration: {exc}")
        rclpy.try_shutdown()
        return 2
    try:
        spin(nodes, lean_requested(args))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
