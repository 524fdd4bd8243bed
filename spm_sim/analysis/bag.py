"""Read one recorded run (MCAP, rosbag2's ros2 profile) into arrays (no ROS import).

Inputs: /grid/snapshot (spm_msgs/SystemSnapshot, required), /grid/events
(spm_msgs/ScenarioEvent), /grid/status (spm_msgs/SimulatorStatus), /machine_NN/command
(spm_msgs/ExcitationCommand, optional) and the MCAP metadata record ``spm_aec``
(scenario_name, scenario_yaml, controller_kind, parameters_yaml, software_version).

The file is read record by record (own lean parser over mcap's record classes, chunk CRCs
checked), so a file cut short - a recorder that was killed - still yields every record
before the cut: the Run is returned with ``complete = False`` and a warning
(``allow_incomplete=False`` refuses it instead). Messages are decoded from the schemas
embedded in the file by ``schema.cdr_decoder`` (primitive arrays straight into numpy: the
default, ``decoder="numpy"``); ``decoder="mcap_ros2"`` uses mcap_ros2's pure-Python decoder
(an independent check, ~5x slower) and ``decoder="rosbags"`` rosbags' deserializer (rosbags
is a test-only dependency of the project, imported only when asked for).
"""

from __future__ import annotations

import logging
import math
import re
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Header, Metadata, Schema

from spm_sim import topics
from spm_sim.analysis.schema import cdr_decoder, ros2msg_schema, schema_name

_LOG = logging.getLogger(__name__)

METADATA_NAME = "spm_aec"
METADATA_KEYS = (
    "scenario_name",
    "scenario_yaml",
    "controller_kind",
    "parameters_yaml",
    "software_version",
)
SNAPSHOT_TYPE = "spm_msgs/msg/SystemSnapshot"
EVENT_TYPE = "spm_msgs/msg/ScenarioEvent"
STATUS_TYPE = "spm_msgs/msg/SimulatorStatus"
COMMAND_TYPE = "spm_msgs/msg/ExcitationCommand"
_COMMAND_TOPIC_RE = re.compile(r"^/machine_(\d+)/command$")
SNAPSHOT_BUS_FIELDS = ("bus_v", "bus_theta")
SNAPSHOT_MACHINE_FIELDS = ("delta", "omega", "p_e", "q_e", "e_q_prime", "e_d_prime", "e_fd", "u")
SIMULATOR_STATES = {0: "waiting", 1: "running", 2: "done", 3: "diverged", 4: "error"}


class RunFileError(Exception):
    """A run file cannot be analysed; the message names the file and the problem."""

    def __init__(self, path: Path | str, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = Path(path)
        self.problem = problem


class RunMismatchError(ValueError):
    """Runs that should share a scenario (one comparison) do not."""


@dataclass(frozen=True)
class Event:
    t: float
    kind: str
    bus: int
    from_bus: int
    to_bus: int
    value: float
    description: str


@dataclass(frozen=True)
class CommandSeries:
    """One machine's commands (ExcitationCommand), sorted by step."""

    machine_index: int  # 1-based
    t: np.ndarray
    step: np.ndarray
    u: np.ndarray
    status: np.ndarray
    controller_kind: str


@dataclass(frozen=True)
class RunMetadata:
    scenario_name: str = ""
    scenario_yaml: str = ""
    controller_kind: str = ""
    parameters_yaml: str = ""
    software_version: str = ""
    present: bool = False  # the spm_aec metadata record was in the file


@dataclass
class Run:
    """One recorded run: snapshot arrays (time along axis 0), events, metadata."""

    path: Path
    t: np.ndarray  # (n,) s, from the snapshot header stamps
    step: np.ndarray  # (n,) lockstep index
    bus_numbers: np.ndarray  # (b,)
    machine_buses: np.ndarray  # (m,)
    bus_v: np.ndarray  # (n, b) pu
    bus_theta: np.ndarray  # (n, b) rad
    delta: np.ndarray  # (n, m) rad
    omega: np.ndarray  # (n, m) rad/s
    p_e: np.ndarray  # (n, m) pu
    q_e: np.ndarray
    e_q_prime: np.ndarray
    e_d_prime: np.ndarray
    e_fd: np.ndarray
    u: np.ndarray
    active_event: list[str]
    events: list[Event] = field(default_factory=list)
    commands: dict[int, CommandSeries] = field(default_factory=dict)
    metadata: RunMetadata = field(default_factory=RunMetadata)
    final_state: str = ""  # last /grid/status state ("done", "diverged", ...), "" if none
    final_message: str = ""
    missed_deadlines: int = 0
    complete: bool = True  # False: file cut short or corrupt after what was read
    warnings: list[str] = field(default_factory=list)

    @property
    def n_machines(self) -> int:
        return len(self.machine_buses)

    @property
    def n_buses(self) -> int:
        return len(self.bus_numbers)

    @property
    def scenario_name(self) -> str:
        return self.metadata.scenario_name or self.path.stem

    @property
    def controller_kind(self) -> str:
        """From the metadata, else from the commands, else "unknown"."""
        if self.metadata.controller_kind:
            return self.metadata.controller_kind
        kinds = {c.controller_kind for c in self.commands.values() if c.controller_kind}
        return kinds.pop() if len(kinds) == 1 else ("mixed" if kinds else "unknown")

    @property
    def label(self) -> str:
        return f"{self.scenario_name}/{self.controller_kind}"

    def event_times(self) -> tuple[float | None, float | None]:
        """Time of the first and of the last event (None when the run has none)."""
        if not self.events:
            return None, None
        times = sorted(e.t for e in self.events)
        return times[0], times[-1]


# ----------------------------------------------------------------------------- decoding
class _RosbagsDecoder:
    """CDR decoding with rosbags, types registered from the file's own schemas."""

    def __init__(self) -> None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self._store = get_typestore(Stores.EMPTY)
        self._get_types = get_types_from_msg
        self._known: set[str] = set()

    def add_schema(self, name: str, encoding: str, data: bytes) -> None:
        if encoding != "ros2msg":
            raise ValueError(f"schema encoding {encoding!r} (only ros2msg is supported)")
        typename = schema_name(name)
        if typename in self._known:
            return
        types = self._get_types(data.decode("utf-8"), typename)
        self._store.register(types)
        self._known.add(typename)

    def decode(self, typename: str, data: bytes) -> Any:
        # Not Typestore.deserialize_cdr: it rejects trailing bytes, and rclpy's
        # serialize_message (Kilted, Fast DDS) returns buffers with a few unused bytes at
        # the end (its size estimate), which mcap_ros2 and rosbag2 tolerate.
        if len(data) < 4 or data[:2] not in (b"\x00\x00", b"\x00\x01"):
            raise ValueError("invalid or unsupported CDR encapsulation header")
        msgdef = self._store.get_msgdef(schema_name(typename))
        func = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
        message, _ = func(memoryview(data)[4:], 0, msgdef.cls, self._store)
        return message


class _CompiledDecoder:
    """A decoder function compiled per schema; subclasses say how (``_compile``)."""

    def __init__(self) -> None:
        self._decoders: dict[str, Callable[[bytes], Any]] = {}

    def _compile(self, name: str, key: str, text: str) -> Callable[[bytes], Any]:
        raise NotImplementedError

    def add_schema(self, name: str, encoding: str, data: bytes) -> None:
        if encoding != "ros2msg":
            raise ValueError(f"schema encoding {encoding!r} (only ros2msg is supported)")
        key = schema_name(name)
        if key not in self._decoders:
            self._decoders[key] = self._compile(name, key, data.decode("utf-8"))

    def decode(self, typename: str, data: bytes) -> Any:
        return self._decoders[schema_name(typename)](data)


class _McapRos2Decoder(_CompiledDecoder):
    """CDR decoding with mcap_ros2's dynamic decoders (pure Python, slower)."""

    def _compile(self, name: str, key: str, text: str) -> Callable[[bytes], Any]:
        from mcap_ros2._dynamic import generate_dynamic

        return generate_dynamic(name, text)[name]


class _NumpyDecoder(_CompiledDecoder):
    """schema.cdr_decoder: primitive arrays straight into numpy (the default, fastest)."""

    def _compile(self, name: str, key: str, text: str) -> Callable[[bytes], Any]:
        return cdr_decoder(key, text)


_DECODERS: dict[str, Callable[[], Any]] = {
    "numpy": _NumpyDecoder,
    "mcap_ros2": _McapRos2Decoder,
    "rosbags": _RosbagsDecoder,
}


@dataclass
class _Raw:
    """Undecoded content of a file, per topic."""

    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)
    channels: dict[int, tuple[str, int]] = field(default_factory=dict)  # id -> (topic, schema)
    messages: dict[str, list[bytes]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    profile: str = ""
    complete: bool = True
    problem: str = ""


_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


class _CutError(Exception):
    """The file stops or is corrupt at this point; what was read before is kept."""


def _record_stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(BytesIO(body))


def _chunk_records(chunk: Any) -> bytes:
    """Decompressed, CRC-checked records of a chunk."""
    if chunk.compression == "zstd":
        import zstandard

        data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise _CutError(f"unsupported chunk compression {chunk.compression!r}")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _CutError("chunk CRC mismatch (corrupt data)")
    return data


class _Scanner:
    """Lean sequential MCAP record parser: only what the analysis needs is decoded.

    mcap's StreamReader parses every message and message-index record field by field in
    Python; skipping the topics we do not read makes whole-file scans several times faster.
    """

    def __init__(self, raw: _Raw, wanted: Callable[[str], bool]) -> None:
        self.raw = raw
        self.wanted = wanted
        self.keep: dict[int, str] = {}  # channel id -> topic, for wanted channels
        self.seen_footer = False

    def records(self, data: bytes, pos: int, end: int) -> Iterator[tuple[int, int, int]]:
        """(opcode, body start, body end) of each record in data[pos:end]."""
        while pos < end:
            if end - pos < _RECORD_HEAD.size:
                raise _CutError("file ends in the middle of a record (truncated)")
            opcode, length = _RECORD_HEAD.unpack_from(data, pos)
            start = pos + _RECORD_HEAD.size
            if start + length > end:
                raise _CutError("file ends in the middle of a record (truncated)")
            yield opcode, start, start + length
            pos = start + length

    def handle(self, opcode: int, data: bytes, start: int, stop: int) -> None:
        if opcode == Opcode.MESSAGE:
            channel_id = _MESSAGE_HEAD.unpack_from(data, start)[0]
            topic = self.keep.get(channel_id)
            if topic is not None:
                self.raw.messages.setdefault(topic, []).append(
                    data[start + _MESSAGE_HEAD.size : stop]
                )
        elif opcode == Opcode.CHUNK:
            inner = _chunk_records(Chunk.read(_record_stream(data[start:stop])))
            keep, messages, head = self.keep, self.raw.messages, _MESSAGE_HEAD
            for op, a, b in self.records(inner, 0, len(inner)):
                if op == Opcode.MESSAGE:  # the hot path, inlined
                    topic = keep.get(head.unpack_from(inner, a)[0])
                    if topic is not None:
                        messages.setdefault(topic, []).append(inner[a + head.size : b])
                else:
                    self.handle(op, inner, a, b)
        elif opcode == Opcode.CHANNEL:
            ch = Channel.read(_record_stream(data[start:stop]))
            self.raw.channels[ch.id] = (ch.topic, ch.schema_id)
            if self.wanted(ch.topic):
                self.keep[ch.id] = ch.topic
        elif opcode == Opcode.SCHEMA:
            sc = Schema.read(_record_stream(data[start:stop]))
            self.raw.schemas[sc.id] = (sc.name, sc.encoding, sc.data)
        elif opcode == Opcode.METADATA:
            md = Metadata.read(_record_stream(data[start:stop]))
            self.raw.metadata[md.name] = dict(md.metadata)
        elif opcode == Opcode.HEADER:
            self.raw.profile = Header.read(_record_stream(data[start:stop])).profile
        elif opcode == Opcode.FOOTER:
            self.seen_footer = True
        # other records (indexes, statistics, attachments, data end) are not needed


def _scan(path: Path, wanted: Callable[[str], bool]) -> _Raw:
    """Read every record of the file; stop (flagging it) where the file is cut or corrupt."""
    data = path.read_bytes()
    if len(data) < len(_MAGIC) or data[: len(_MAGIC)] != _MAGIC:
        raise RunFileError(path, "not an MCAP file (bad or missing magic bytes)")
    raw = _Raw()
    scanner = _Scanner(raw, wanted)
    end = len(data)
    try:
        for opcode, start, stop in scanner.records(data, len(_MAGIC), end):
            try:
                scanner.handle(opcode, data, start, stop)
            except _CutError:
                raise
            except Exception as exc:  # a malformed record body: keep what came before it
                raise _CutError(f"unreadable record (opcode {opcode:#x}): {exc}") from exc
            if scanner.seen_footer:
                if data[stop:] != _MAGIC:
                    raise _CutError("bad closing magic bytes")
                break
    except _CutError as cut:
        raw.complete, raw.problem = False, str(cut)
    if raw.complete and not scanner.seen_footer:
        raw.complete, raw.problem = False, "no footer (recording not closed)"
    return raw


def _decode_topic(
    raw: _Raw, topic: str, expected_type: str, decoder: Any, path: Path
) -> list[Any]:
    payloads = raw.messages.get(topic, [])
    if not payloads:
        return []
    schema_ids = {sid for (tp, sid) in raw.channels.values() if tp == topic}
    if len(schema_ids) != 1 or next(iter(schema_ids)) not in raw.schemas:
        raise RunFileError(path, f"topic {topic} has no (or several) schemas")
    name, encoding, data = raw.schemas[schema_ids.pop()]
    if schema_name(name) != schema_name(expected_type):
        raise RunFileError(path, f"topic {topic} carries {name}, expected {expected_type}")
    if encoding != "ros2msg" or not data:
        # rosbag2 leaves the definition empty when it cannot find it: use our own copy
        _LOG.warning("%s: %s has no usable embedded schema (%r), using the local definition",
                     path, topic, encoding)
        encoding, data = "ros2msg", ros2msg_schema(expected_type).encode()
    try:
        decoder.add_schema(name, encoding, data)
        return [decoder.decode(name, payload) for payload in payloads]
    except Exception as exc:  # decoder libraries raise many types; name the file and topic
        raise RunFileError(path, f"cannot decode {topic} as {name}: {exc}") from exc


def _stamp(header: Any) -> float:
    # integer ns first: 0.03 s stays 0.03, not 0.030000000000000002
    return (int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)) / 1e9


def _field(msg: Any, name: str) -> Any:
    return msg[name] if isinstance(msg, Mapping) else getattr(msg, name)


def _snapshot_arrays(msgs: list[Any], path: Path) -> dict[str, Any]:
    steps = np.array([int(_field(m, "step")) for m in msgs], dtype=np.int64)
    order = np.argsort(steps, kind="stable")
    # A repeated step (re-published sample) keeps its last copy.
    keep = np.ones(len(order), dtype=bool)
    keep[:-1] = steps[order][1:] != steps[order][:-1]
    msgs = [msgs[i] for i in order[keep]]
    first = msgs[0]
    bus_numbers = np.asarray(_field(first, "bus_numbers"), dtype=np.int64)
    machine_buses = np.asarray(_field(first, "machine_buses"), dtype=np.int64)
    b, m = len(bus_numbers), len(machine_buses)
    out: dict[str, Any] = {
        "t": np.array([_stamp(_field(x, "header")) for x in msgs]),
        "step": np.array([int(_field(x, "step")) for x in msgs], dtype=np.int64),
        "bus_numbers": bus_numbers,
        "machine_buses": machine_buses,
        "active_event": [str(_field(x, "active_event")) for x in msgs],
        "n_duplicates": int((~keep).sum()),
    }
    for names, size in ((SNAPSHOT_BUS_FIELDS, b), (SNAPSHOT_MACHINE_FIELDS, m)):
        for name in names:
            rows = [np.asarray(_field(x, name), dtype=float) for x in msgs]
            bad = [k for k, r in enumerate(rows) if r.shape != (size,)]
            if bad:
                raise RunFileError(
                    path,
                    f"snapshot step {out['step'][bad[0]]}: {name} has {rows[bad[0]].size} "
                    f"values, expected {size}",
                )
            out[name] = np.vstack(rows) if rows else np.empty((0, size))
    return out


def _events(msgs: Iterable[Any]) -> list[Event]:
    events = [
        Event(
            t=_stamp(_field(x, "header")),
            kind=str(_field(x, "kind")),
            bus=int(_field(x, "bus")),
            from_bus=int(_field(x, "from_bus")),
            to_bus=int(_field(x, "to_bus")),
            value=float(_field(x, "value")),
            description=str(_field(x, "description")),
        )
        for x in msgs
    ]
    # An event re-published (e.g. for a late subscriber) is one event.
    unique = {(e.t, e.kind, e.bus, e.from_bus, e.to_bus): e for e in events}
    return sorted(unique.values(), key=lambda e: e.t)


def _commands(msgs: list[Any], machine_index: int) -> CommandSeries:
    msgs = sorted(msgs, key=lambda x: int(_field(x, "step")))
    kinds = {str(_field(x, "controller_kind")) for x in msgs}
    return CommandSeries(
        machine_index=machine_index,
        t=np.array([_stamp(_field(x, "header")) for x in msgs]),
        step=np.array([int(_field(x, "step")) for x in msgs], dtype=np.int64),
        u=np.array([float(_field(x, "u")) for x in msgs]),
        status=np.array([int(_field(x, "status")) for x in msgs], dtype=np.int64),
        controller_kind=kinds.pop() if len(kinds) == 1 else ",".join(sorted(kinds)),
    )


def _metadata(raw: _Raw, warn: Callable[[str], None]) -> RunMetadata:
    record = raw.metadata.get(METADATA_NAME)
    if record is None:
        warn(f"no '{METADATA_NAME}' metadata record: scenario and controller unknown")
        return RunMetadata()
    missing = [k for k in METADATA_KEYS if k not in record]
    if missing:
        warn(f"metadata record '{METADATA_NAME}' lacks {missing}")
    return RunMetadata(present=True, **{k: str(record.get(k, "")) for k in METADATA_KEYS})


def read_run(
    path: str | Path,
    *,
    commands: bool = False,
    allow_incomplete: bool = True,
    decoder: str = "numpy",
) -> Run:
    """Read one MCAP run. Raises RunFileError for files that cannot be analysed."""
    path = Path(path)
    if not path.is_file():
        raise RunFileError(path, "no such file")
    if decoder not in _DECODERS:
        raise ValueError(f"decoder must be one of {sorted(_DECODERS)}, got {decoder!r}")
    warnings: list[str] = []

    def warn(text: str) -> None:
        warnings.append(text)
        _LOG.warning("%s: %s", path, text)

    def wanted(topic: str) -> bool:
        if topic in (topics.SNAPSHOT, topics.EVENTS, topics.STATUS):
            return True
        return commands and _COMMAND_TOPIC_RE.match(topic) is not None

    raw = _scan(path, wanted)
    if not raw.complete:
        if not allow_incomplete:
            raise RunFileError(path, f"incomplete recording: {raw.problem}")
        warn(f"incomplete recording, analysing what was read: {raw.problem}")
    if raw.profile and raw.profile != "ros2":
        warn(f"MCAP profile is {raw.profile!r}, expected 'ros2'")
    dec = _DECODERS[decoder]()
    snapshots = _decode_topic(raw, topics.SNAPSHOT, SNAPSHOT_TYPE, dec, path)
    if not snapshots:
        present = sorted({tp for tp, _ in raw.channels.values()})
        raise RunFileError(
            path, f"no {topics.SNAPSHOT} messages (topics in the file: {present or 'none'})"
        )
    arrays = _snapshot_arrays(snapshots, path)
    if arrays.pop("n_duplicates"):
        warn("repeated snapshot steps: the last copy of each was kept")
    if len(arrays["t"]) < 2:
        raise RunFileError(path, "fewer than 2 snapshots: nothing to analyse")
    events = _events(_decode_topic(raw, topics.EVENTS, EVENT_TYPE, dec, path))
    if not events:
        warn(f"no {topics.EVENTS} messages: indices are taken from the first sample")
    _check_coverage(arrays["step"], arrays["t"], events, warn)
    run = Run(path=path, events=events, metadata=_metadata(raw, warn), warnings=warnings,
              complete=raw.complete, **arrays)
    _read_status(run, _decode_topic(raw, topics.STATUS, STATUS_TYPE, dec, path))
    if commands:
        for topic in sorted(raw.messages):
            match = _COMMAND_TOPIC_RE.match(topic)
            if match:
                j = int(match[1])
                run.commands[j] = _commands(_decode_topic(raw, topic, COMMAND_TYPE, dec, path), j)
    _check_finite(run, warn)
    return run


def _check_coverage(
    steps: np.ndarray, t: np.ndarray, events: Sequence[Event], warn: Callable[[str], None]
) -> None:
    """The first sample is the reference: say so when it is not the initial equilibrium."""
    if steps[0] != 0:
        warn(f"recording starts at step {steps[0]} (t = {t[0]:g} s), not 0: the reference "
             "(first sample) may not be the pre-disturbance equilibrium")
    if events and events[0].t < t[0]:
        warn(f"first event (t = {events[0].t:g} s) precedes the first snapshot "
             f"(t = {t[0]:g} s): references are post-disturbance values")
    missing = int(steps[-1] - steps[0] + 1 - len(steps))
    if missing:
        warn(f"{missing} snapshot steps missing between {steps[0]} and {steps[-1]}")


def _read_status(run: Run, msgs: list[Any]) -> None:
    if not msgs:
        return
    # The last terminal state (done / diverged / error) if any, else the last status sent.
    terminal = [x for x in msgs if int(_field(x, "state")) in (2, 3, 4)]
    last = terminal[-1] if terminal else msgs[-1]
    run.final_state = SIMULATOR_STATES.get(int(_field(last, "state")), "unknown")
    run.final_message = str(_field(last, "message"))
    run.missed_deadlines = int(_field(last, "missed_deadlines"))
    if run.final_state in ("diverged", "error"):
        msg = f"simulator ended in state {run.final_state!r}: {run.final_message}"
        run.warnings.append(msg)
        _LOG.warning("%s: %s", run.path, msg)


def _check_finite(run: Run, warn: Callable[[str], None]) -> None:
    for name in ("bus_v", "omega", "q_e", "e_fd"):
        values = getattr(run, name)
        if not np.isfinite(values).all():
            k = int(np.argmax(~np.isfinite(values).all(axis=1)))
            warn(f"{name} has non-finite values from t = {run.t[k]:.4g} s")


def run_from_arrays(
    arrays: Mapping[str, Any],
    events: Sequence[Event] = (),
    metadata: RunMetadata | None = None,
    path: str | Path = "<memory>",
) -> Run:
    """A Run from in-memory arrays (Run field names; e.g. an offline simulation's results).

    Missing per-machine / per-bus arrays are filled with NaN.
    """
    t = np.asarray(arrays["t"], dtype=float)
    bus_numbers = np.asarray(arrays["bus_numbers"], dtype=np.int64)
    machine_buses = np.asarray(arrays["machine_buses"], dtype=np.int64)
    shapes = {name: (len(t), len(bus_numbers)) for name in SNAPSHOT_BUS_FIELDS}
    shapes.update({name: (len(t), len(machine_buses)) for name in SNAPSHOT_MACHINE_FIELDS})
    filled = {
        name: (np.asarray(arrays[name], dtype=float).reshape(shape) if name in arrays
               else np.full(shape, np.nan))
        for name, shape in shapes.items()
    }
    return Run(
        path=Path(path),
        t=t,
        step=np.asarray(arrays.get("step", np.arange(len(t))), dtype=np.int64),
        bus_numbers=bus_numbers,
        machine_buses=machine_buses,
        active_event=[str(x) for x in arrays.get("active_event", [""] * len(t))],
        events=sorted(events, key=lambda e: e.t),
        metadata=metadata or RunMetadata(),
        **filled,
    )


# ----------------------------------------------------------------------------- comparisons
def _scenario_key(run: Run) -> tuple[str, str]:
    """What must agree between runs of one comparison: the scenario without its controllers."""
    import yaml

    text = run.metadata.scenario_yaml
    if not text:
        return run.metadata.scenario_name, ""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError:
        return run.metadata.scenario_name, text
    if isinstance(doc, dict):
        doc = {k: v for k, v in doc.items() if k != "controllers"}
    return run.metadata.scenario_name, yaml.safe_dump(doc, sort_keys=True)


def _event_signature(run: Run) -> list[tuple[float, str, int, int, int]]:
    return [(round(e.t, 6), e.kind, e.bus, e.from_bus, e.to_bus) for e in run.events]


def check_same_scenario(runs: Sequence[Run]) -> None:
    """Raise RunMismatchError unless all runs are of one scenario (controllers may differ)."""
    if len(runs) < 2:
        return
    ref = runs[0]
    for run in runs[1:]:
        problems = []
        key_ref, key = _scenario_key(ref), _scenario_key(run)
        if key_ref[0] and key[0] and key_ref[0] != key[0]:
            problems.append(f"scenario {key[0]!r} vs {key_ref[0]!r}")
        elif key_ref[1] and key[1] and key_ref[1] != key[1]:
            problems.append("scenario YAML differs (beyond the controllers)")
        if run.n_buses != ref.n_buses or run.n_machines != ref.n_machines:
            problems.append(
                f"{run.n_buses} buses/{run.n_machines} machines vs "
                f"{ref.n_buses}/{ref.n_machines}"
            )
        if _event_signature(run) != _event_signature(ref):
            problems.append("different event sequences")
        if problems:
            raise RunMismatchError(
                f"{run.path} and {ref.path} are not runs of one scenario: " + "; ".join(problems)
            )


# ----------------------------------------------------------------------------- writing
def _stamp_dict(t: float) -> dict[str, int]:
    ns = round(t * 1e9)
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _header(t: float, frame_id: str = "") -> dict[str, Any]:
    return {"stamp": _stamp_dict(t), "frame_id": frame_id}


def snapshot_message(run_arrays: Mapping[str, Any], k: int) -> dict[str, Any]:
    """Message dict (mcap_ros2 writer) of sample k of snapshot arrays shaped like a Run."""
    msg: dict[str, Any] = {
        "header": _header(float(run_arrays["t"][k])),
        "step": int(run_arrays["step"][k]) if "step" in run_arrays else k,
        "bus_numbers": [int(x) for x in run_arrays["bus_numbers"]],
        "machine_buses": [int(x) for x in run_arrays["machine_buses"]],
        "active_event": str(run_arrays.get("active_event", [""] * (k + 1))[k]),
    }
    for name in SNAPSHOT_BUS_FIELDS + SNAPSHOT_MACHINE_FIELDS:
        values = run_arrays.get(name)
        width = len(msg["bus_numbers"] if name in SNAPSHOT_BUS_FIELDS else msg["machine_buses"])
        msg[name] = [0.0] * width if values is None else [float(v) for v in values[k]]
    return msg


def write_run(
    path: str | Path,
    arrays: Mapping[str, Any],
    events: Sequence[Event] = (),
    metadata: Mapping[str, str] | None = None,
    commands: Mapping[int, CommandSeries] | None = None,
    final_state: int | None = 2,
    chunk_size: int = 1024 * 1024,
) -> Path:
    """Write snapshot arrays (Run field names) as a rosbag2-style MCAP file.

    For tests and offline tools: the same profile, encodings and schemas as the recorder
    (profile ros2, ros2msg schemas from schema.ros2msg_schema, CDR messages, log time = stamp).
    """
    from mcap_ros2.writer import Writer

    path = Path(path)
    with path.open("wb") as stream:
        writer = Writer(stream, chunk_size=chunk_size)
        schemas = {
            t: writer.register_msgdef(t, ros2msg_schema(t))
            for t in (SNAPSHOT_TYPE, EVENT_TYPE, STATUS_TYPE, COMMAND_TYPE)
        }
        for item in _messages(arrays, events, commands or {}, final_state):
            topic, typename, t, msg = item
            ns = round(t * 1e9)
            writer.write_message(topic, schemas[typename], msg, log_time=ns, publish_time=ns)
        if metadata is not None:
            # mcap_ros2's Writer has no metadata call; its inner mcap Writer does.
            writer._writer.add_metadata(METADATA_NAME, dict(metadata))
        writer.finish()
    return path


def _messages(
    arrays: Mapping[str, Any],
    events: Sequence[Event],
    commands: Mapping[int, CommandSeries],
    final_state: int | None,
) -> Iterator[tuple[str, str, float, dict[str, Any]]]:
    items: list[tuple[float, int, str, str, dict[str, Any]]] = []
    for k in range(len(arrays["t"])):
        t = float(arrays["t"][k])
        items.append((t, 1, topics.SNAPSHOT, SNAPSHOT_TYPE, snapshot_message(arrays, k)))
    for e in events:
        msg = {
            "header": _header(e.t), "kind": e.kind, "bus": e.bus, "from_bus": e.from_bus,
            "to_bus": e.to_bus, "value": e.value, "description": e.description,
        }
        items.append((e.t, 0, topics.EVENTS, EVENT_TYPE, msg))
    for j, c in commands.items():
        for k in range(len(c.t)):
            msg = {
                "header": _header(float(c.t[k])), "machine_index": j, "step": int(c.step[k]),
                "u": float(c.u[k]), "controller_kind": c.controller_kind,
                "controller_id": f"/machine_{j:02d}/controller", "status": int(c.status[k]),
                "rejected_inputs": 0,
            }
            items.append((float(c.t[k]), 2, topics.command_topic(j), COMMAND_TYPE, msg))
    if final_state is not None:
        t_end = float(arrays["t"][-1])
        msg = {
            "header": _header(t_end), "state": final_state, "step": len(arrays["t"]) - 1,
            "machines_total": len(arrays["machine_buses"]),
            "machines_ready": len(arrays["machine_buses"]), "missed_deadlines": 0,
            "missed_now": [], "rejected_now": [], "step_wall_ms": 0.0,
            "real_time_factor": math.nan, "message": SIMULATOR_STATES.get(final_state, ""),
        }
        items.append((t_end, 3, topics.STATUS, STATUS_TYPE, msg))
    items.sort(key=lambda x: (x[0], x[1]))
    for t, _, topic, typename, msg in items:
        yield topic, typename, t, msg
