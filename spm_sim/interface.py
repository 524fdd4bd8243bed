"""The machine interface of a run: the one place for its vocabulary (no ROS import).

Everything the simulator, the controllers, the ROS runtime, the recorder, replay and the
analysis must agree on lives here, so that each of them reads it instead of restating it:

- **Machine identity** (:class:`MachineId`): a machine is known by its 1-based index on the
  wire (message fields, topic names, parameters, logs) and by its 0-based position in the
  arrays of the numerics (generator-table order). ``MachineId.from_position(j)`` and
  ``MachineId.position`` are the only conversions between the two in the project.
- **Names**: namespaces (``/machine_07``), node names, topic names and the pattern that
  parses a machine topic back.
- **The topic table** (:func:`run_topics`): every topic a run publishes, with its message
  type and QoS as plain data; ``spm_runtime.qos`` turns the QoS into rclpy profiles.
- **Status and state codes** of spm_msgs (ExcitationCommand.STATUS_*,
  SimulatorStatus.STATE_*, ControllerStatus.ESTIMATOR_*), restated here for the ROS-free
  layers; a test checks that they equal the message constants.
- **Stamps**: simulation time in s <-> integer ns (sec, nanosec), exact on the sampling grids.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import ClassVar

# ----------------------------------------------------------------------------- machine id


class MachineId(int):
    """A machine's identity: its 1-based index (1..m, the order of the case's generator
    table). Behaves as that int (message fields take it as is); ``position`` is its 0-based
    index in the numerics' arrays."""

    PREFIX: ClassVar[str] = "machine_"
    _NAME_RE: ClassVar[re.Pattern[str]] = re.compile(r"^/?machine_(\d+)(?:/.*)?$")

    def __new__(cls, index: int) -> MachineId:
        if isinstance(index, bool) or int(index) != index or index < 1:
            raise ValueError(f"machine index is 1-based, got {index!r}")
        return super().__new__(cls, int(index))

    @classmethod
    def from_position(cls, position: int) -> MachineId:
        """The machine at 0-based array position ``position``."""
        return cls(int(position) + 1)

    @classmethod
    def parse(cls, text: str | int) -> MachineId:
        """From 7, "7", "machine_07", "/machine_07" or a topic/node name under it."""
        if isinstance(text, int):
            return cls(text)
        match = cls._NAME_RE.match(text.strip())
        if match is None and text.strip().isdigit():
            return cls(int(text))
        if match is None:
            raise ValueError(f"not a machine name or index: {text!r}")
        return cls(int(match[1]))

    @classmethod
    def all(cls, n_machines: int) -> list[MachineId]:
        """Machines 1..n in order."""
        return [cls.from_position(j) for j in range(n_machines)]

    @property
    def position(self) -> int:
        """0-based index into the numerics' per-machine arrays."""
        return int(self) - 1

    @property
    def name(self) -> str:
        """machine_07 (frame id of its measurements, key in scenario files)."""
        return f"{self.PREFIX}{int(self):02d}"

    @property
    def namespace(self) -> str:
        return f"/{self.name}"

    @property
    def measurement_topic(self) -> str:
        return f"{self.namespace}/measurement"

    @property
    def command_topic(self) -> str:
        return f"{self.namespace}/command"

    @property
    def controller_status_topic(self) -> str:
        return f"{self.namespace}/controller_status"

    @property
    def operating_point_topic(self) -> str:
        """The run's step-0 sample of this machine, latched: a controller that joins mid-run
        takes its equilibrium from it (not from a mid-transient sample)."""
        return f"{self.namespace}/operating_point"

    @property
    def controller_node(self) -> str:
        """Fully qualified name of its controller node (also its params-file section)."""
        return f"{self.namespace}/{CONTROLLER_NODE}"

    def check(self, n_machines: int) -> MachineId:
        """Self, or ValueError when outside 1..n_machines."""
        if self > n_machines:
            raise ValueError(f"machine index {int(self)} out of range 1..{n_machines}")
        return self

    def __repr__(self) -> str:
        return f"MachineId({int(self)})"


def machine_names(positions) -> list[str]:
    """machine_NN names of 0-based positions (for messages and logs)."""
    return [MachineId.from_position(j).name for j in positions]


def wire_indices(positions) -> list[int]:
    """1-based indices of 0-based positions (message fields such as missed_now)."""
    return [int(MachineId.from_position(j)) for j in positions]


# ----------------------------------------------------------------------------- names
SIMULATOR_NODE = "simulator"
CONTROLLER_NODE = "controller"
RECORDER_NODE = "recorder"
LAUNCHER_NODE = "launcher"

CLOCK = "/clock"
SNAPSHOT = "/grid/snapshot"
EVENTS = "/grid/events"
STATUS = "/grid/status"
RECORDER_READY = "/recorder/ready"  # std_msgs/Bool, latched: every topic of the run matched

# ScenarioEvent kinds reported on /grid/events besides the scenario's own events
# (spm_sim.events): by the simulator, refused commands and inputs clamped to the plant's limit;
# by a controller, samples it refused as not genuine. Not scenario events: the analysis keeps
# them out of the event timeline.
EVENT_INTRUSION = "intrusion"
EVENT_CLAMPED = "input_clamped"
EVENT_MEASUREMENT_INTRUSION = "measurement_intrusion"
RUNTIME_EVENT_KINDS = (EVENT_INTRUSION, EVENT_CLAMPED, EVENT_MEASUREMENT_INTRUSION)

MEASUREMENT_TYPE = "spm_msgs/msg/MachineMeasurement"
COMMAND_TYPE = "spm_msgs/msg/ExcitationCommand"
CONTROLLER_STATUS_TYPE = "spm_msgs/msg/ControllerStatus"
SNAPSHOT_TYPE = "spm_msgs/msg/SystemSnapshot"
EVENT_TYPE = "spm_msgs/msg/ScenarioEvent"
STATUS_TYPE = "spm_msgs/msg/SimulatorStatus"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
READY_TYPE = "std_msgs/msg/Bool"

_MACHINE_TOPIC_RE = re.compile(
    r"^/machine_(\d+)/(measurement|command|controller_status|operating_point)$")


def machine_topic(topic: str) -> tuple[MachineId, str] | None:
    """(machine, "measurement" | "command" | "controller_status" | "operating_point") of a
    machine topic."""
    match = _MACHINE_TOPIC_RE.match(topic)
    return (MachineId(int(match[1])), match[2]) if match else None


# ----------------------------------------------------------------------------- QoS, table
@dataclass(frozen=True)
class QosSpec:
    """A topic's QoS as plain data (keep-last history of ``depth``)."""

    depth: int
    reliable: bool = True
    latched: bool = False  # transient-local durability: a late joiner gets the last samples


# Lockstep traffic (measurements, commands) is best effort: the lockstep is a request/response
# protocol with its own re-sends (the simulator re-sends a sample whose answer is late, a
# controller answers a repeat from its cache; docs/design.md, "Lockstep"), so DDS's
# per-sample reliability (heartbeats, ACKNACKs, repairs) is not needed and measured about a
# third of the CPU of a step. LOCKSTEP_RELIABLE_QOS is the previous design (DDS reliability),
# kept as an option to measure against. The depth of 100 is for a recorder process, which
# takes every topic and may fall a few steps behind on a loaded host. Status and events are
# latched so that a late joiner (launcher, recorder) still gets the latest.
MEASUREMENT_QOS = QosSpec(100, reliable=False)
COMMAND_QOS = QosSpec(100, reliable=False)
LOCKSTEP_RELIABLE_QOS = QosSpec(100)
# A controller acts on its machine's newest sample only: its measurement reader keeps one, so a
# controller that falls behind (realtime mode on a loaded host) skips stale samples instead of
# answering a growing queue of old ones; in lockstep only one step is outstanding (re-sends are
# the same sample), so nothing is lost.
CONTROLLER_MEASUREMENT_DEPTH = 1
SNAPSHOT_QOS = QosSpec(100)
STATUS_QOS = QosSpec(10, latched=True)
# The simulator's own recording takes the controllers' status best effort (a subscription may
# ask for less than the publisher offers: ROS 2 docs, "About Quality of Service settings", QoS
# compatibilities): no HEARTBEAT/ACKNACK exchange between the 54 status writers and the
# simulator; a status lost on the wire is missing from the file (docs/design.md). The writers
# stay reliable and latched for every other reader (the recorder process, `ros2 topic echo`,
# Foxglove).
STATUS_RECORDING_QOS = QosSpec(10, reliable=False)
EVENTS_QOS = QosSpec(100, latched=True)
CLOCK_QOS = QosSpec(1, reliable=False)
OPERATING_POINT_QOS = QosSpec(1, latched=True)  # published once, after the handshake


@dataclass(frozen=True)
class TopicSpec:
    topic: str
    type_name: str  # pkg/msg/Type
    qos: QosSpec
    publisher: str  # who publishes it (documentation and graph checks)
    machine: MachineId | None = None  # the machine a per-machine topic belongs to


def grid_topics() -> list[TopicSpec]:
    """The simulator's system-wide topics."""
    return [
        TopicSpec(CLOCK, CLOCK_TYPE, CLOCK_QOS, SIMULATOR_NODE),
        TopicSpec(SNAPSHOT, SNAPSHOT_TYPE, SNAPSHOT_QOS, SIMULATOR_NODE),
        TopicSpec(EVENTS, EVENT_TYPE, EVENTS_QOS, SIMULATOR_NODE),
        TopicSpec(STATUS, STATUS_TYPE, STATUS_QOS, SIMULATOR_NODE),
    ]


def machine_topics(machine: MachineId) -> list[TopicSpec]:
    """One machine's measurement and operating point (simulator -> its controller), command
    and controller status (its controller -> simulator, recorder)."""
    return [
        TopicSpec(machine.measurement_topic, MEASUREMENT_TYPE, MEASUREMENT_QOS, SIMULATOR_NODE,
                  machine),
        TopicSpec(machine.command_topic, COMMAND_TYPE, COMMAND_QOS, machine.controller_node,
                  machine),
        TopicSpec(machine.controller_status_topic, CONTROLLER_STATUS_TYPE, STATUS_QOS,
                  machine.controller_node, machine),
        TopicSpec(machine.operating_point_topic, MEASUREMENT_TYPE, OPERATING_POINT_QOS,
                  SIMULATOR_NODE, machine),
    ]


def run_topics(n_machines: int) -> list[TopicSpec]:
    """Every topic a run publishes (what the recorder records)."""
    out = grid_topics()
    for machine in MachineId.all(n_machines):
        out += machine_topics(machine)
    return out


# ----------------------------------------------------------------------------- codes
# spm_msgs/ExcitationCommand STATUS_* (msgs/msg/ExcitationCommand.msg)
STATUS_OK = 0  # u computed from this step's measurement
STATUS_HELD = 1  # measurement rejected: last valid u held
STATUS_ZERO = 2  # measurement rejected: u = 0
STATUS_NOT_READY = 3  # no equilibrium yet: u = 0

# spm_msgs/SimulatorStatus STATE_* (msgs/msg/SimulatorStatus.msg)
STATE_WAITING = 0
STATE_RUNNING = 1
STATE_DONE = 2
STATE_DIVERGED = 3
STATE_ERROR = 4
STATE_NAMES = {STATE_WAITING: "waiting", STATE_RUNNING: "running", STATE_DONE: "done",
               STATE_DIVERGED: "diverged", STATE_ERROR: "error"}
TERMINAL_STATES = (STATE_DONE, STATE_DIVERGED, STATE_ERROR)

# ControllerStatus.ESTIMATOR_* (msgs/msg/ControllerStatus.msg)
ESTIMATOR_NONE = 0  # a source without a filter (plant, algebraic)
ESTIMATOR_TRACKING = 1
ESTIMATOR_PREDICTING = 2  # no measurement update (V_t below estimator.v_t_min)
ESTIMATOR_OUTLIER = 3  # the last sample was rejected by the innovation gate
ESTIMATOR_RESET = 4  # covariance reset after persistent rejections
ESTIMATOR_DIVERGED = 5  # estimate not used: the controller holds or zeroes u
ESTIMATOR_STATE_NAMES = {ESTIMATOR_NONE: "none", ESTIMATOR_TRACKING: "tracking",
                         ESTIMATOR_PREDICTING: "predicting", ESTIMATOR_OUTLIER: "outlier",
                         ESTIMATOR_RESET: "reset", ESTIMATOR_DIVERGED: "diverged"}

# ----------------------------------------------------------------------------- stamps
NS_PER_S = 1_000_000_000


def to_ns(t: float) -> int:
    """Time in s as integer ns (exact for the sampling grids used: multiples of 1 µs)."""
    return round(t * NS_PER_S)


def stamp_parts(t: float) -> tuple[int, int]:
    """(sec, nanosec) of a time in s, as in builtin_interfaces/Time."""
    return divmod(to_ns(t), NS_PER_S)


def stamp_seconds(sec: int, nanosec: int) -> float:
    """A (sec, nanosec) stamp in s, through integer ns (0.03 s stays 0.03)."""
    return (int(sec) * NS_PER_S + int(nanosec)) / NS_PER_S
