"""Between spm_msgs messages and the plain dataclasses of the core (thin, no logic).

Two forms of the lockstep's messages: message objects (rclpy serializes them), and CDR bytes
made and read with layouts compiled from the .msg definitions (spm_runtime.cdr), which the
lockstep's hot path uses (`Publisher.publish(bytes)`, `raw=True` subscriptions: no Python
message object per sample). The bytes are the same spm_msgs types on the wire.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Callable
from dataclasses import fields
from functools import cache
from typing import Any, NamedTuple

import numpy as np
from builtin_interfaces.msg import Time
from spm_msgs.msg import ExcitationCommand, MachineMeasurement, ScenarioEvent

from spm_runtime.auth import NO_RUN_ID, CommandSigner, RunKeys
from spm_runtime.cdr import (
    FixedLayout,
    ScalarReader,
    SchemaError,
    compile_bytes_field_reader,
    compile_encoder,
    message_definitions,
)
from spm_runtime.sample_gate import ReceivedSample
from spm_sim.interface import (
    COMMAND_TYPE,
    MEASUREMENT_TYPE,
    SNAPSHOT_TYPE,
    MachineId,
    stamp_parts,
    stamp_seconds,
)
from spm_sim.measurement import LocalMeasurement, MeasurementSet
from spm_sim.trajectory import EventRecord

WIRES = ("bytes", "messages")  # CDR bytes on the hot path, or rclpy message objects
STAMP_SEC, STAMP_NANOSEC = "header.stamp.sec", "header.stamp.nanosec"
FRAME_ID = "header.frame_id"
RUN_ID, AUTH_TAG = "run_id", "auth_tag"
# MeasurementDecoder builds LocalMeasurement from positional values in this order
assert [f.name for f in fields(LocalMeasurement)] == [
    "machine_index", "bus", "step", "t", *LocalMeasurement.QUANTITIES]


def sim_time(t: float) -> Time:
    """Simulation time t (s) as a ROS time; exact for the sampling grids we use (ns)."""
    sec, nanosec = stamp_parts(t)
    return Time(sec=sec, nanosec=nanosec)


def seconds(stamp: Time) -> float:
    return stamp_seconds(stamp.sec, stamp.nanosec)


def measurement_messages(buses, run_id: bytes = NO_RUN_ID) -> list[MachineMeasurement]:
    """One reusable message per machine with its fixed fields set (see fill_measurements)."""
    msgs = []
    for j, bus in enumerate(buses):
        machine = MachineId.from_position(j)
        msg = MachineMeasurement()
        msg.header.frame_id = machine.name
        msg.machine_index = machine
        msg.bus = int(bus)
        msg.run_id = list(run_id)
        msgs.append(msg)
    return msgs


def fill_measurements(msgs: list[MachineMeasurement], meas: MeasurementSet,
                      signers: list[CommandSigner]) -> None:
    """Write sample meas into the messages, each tagged with its machine's key (rclpy
    serializes at publish: reuse is safe)."""
    stamp = sim_time(meas.t)
    rows = quantity_rows(meas)
    for msg, row, signer in zip(msgs, rows, signers, strict=True):
        msg.header.stamp = stamp
        msg.step = meas.step
        for name, value in zip(LocalMeasurement.QUANTITIES, row, strict=True):
            setattr(msg, name, value)
        msg.auth_tag = list(signer.sample_tag(msg.machine_index, msg.bus, meas.step,
                                              stamp.sec, stamp.nanosec, row))


def tag_measurement(msg: MachineMeasurement, signer: CommandSigner) -> MachineMeasurement:
    """msg with its tag set: signer's (its machine's key of a run) over its fields as they are
    (and its run id set to the signer's): the replay's and the tests' samples."""
    msg.run_id = list(signer.run_id)
    msg.auth_tag = list(signer.sample_tag(
        msg.machine_index, msg.bus, msg.step, msg.header.stamp.sec, msg.header.stamp.nanosec,
        [getattr(msg, q) for q in LocalMeasurement.QUANTITIES]))
    return msg


def local_measurement(msg: MachineMeasurement) -> ReceivedSample:
    """The sample, the run id and the tag it carries (wire "messages")."""
    quantities = tuple(getattr(msg, name) for name in LocalMeasurement.QUANTITIES)
    m = LocalMeasurement(msg.machine_index, msg.bus, msg.step, seconds(msg.header.stamp),
                         *quantities)
    return ReceivedSample(m, bytes(msg.run_id), msg.header.stamp.sec, msg.header.stamp.nanosec,
                          quantities, bytes(msg.auth_tag))


def command_message(signer: CommandSigner, machine: MachineId, stamp: Time, step: int,
                    u: float, status: int, kind: str, controller_id: str,
                    rejected_inputs: int) -> ExcitationCommand:
    """An ExcitationCommand message object, tagged (wire "messages")."""
    cmd = ExcitationCommand()
    cmd.header.stamp = stamp
    cmd.header.frame_id = machine.name
    cmd.machine_index = machine
    cmd.step = step
    cmd.u = u
    cmd.controller_kind = kind
    cmd.controller_id = controller_id
    cmd.status = status
    cmd.rejected_inputs = rejected_inputs
    cmd.run_id = list(signer.run_id)
    cmd.auth_tag = list(signer.tag(machine, step, u, status))
    return cmd


def command_fields(msg: ExcitationCommand) -> tuple[int, int, float, int, bytes, bytes]:
    """(machine_index, step, u, status, run_id, auth_tag) of a message object."""
    return (msg.machine_index, msg.step, msg.u, msg.status, bytes(msg.run_id),
            bytes(msg.auth_tag))


def event_message(ev: EventRecord, run_id: bytes) -> ScenarioEvent:
    msg = ScenarioEvent()
    msg.header.stamp = sim_time(ev.t)
    msg.run_id = list(run_id)
    msg.kind, msg.bus, msg.from_bus, msg.to_bus = ev.kind, ev.bus, ev.from_bus, ev.to_bus
    msg.value, msg.description = ev.value, ev.description
    return msg


def report_message(kind: str, bus: int, text: str, t: float, run_id: bytes) -> ScenarioEvent:
    """A report on /grid/events (interface.RUNTIME_EVENT_KINDS): an intrusion, a clamp."""
    msg = ScenarioEvent(kind=kind, bus=int(bus), value=math.nan, description=text,
                        run_id=list(run_id))
    msg.header.stamp = sim_time(t)
    return msg


# ----------------------------------------------------------------------------- CDR bytes
@cache
def definitions(type_name: str) -> dict[str, str]:
    return message_definitions(type_name)


@cache
def run_id_reader(type_name: str) -> Callable[[bytes], bytes] | None:
    """CDR bytes of a message of this type -> the run id it carries, without decoding the rest;
    None for a type without one (/clock)."""
    return compile_bytes_field_reader(type_name, definitions(type_name), RUN_ID)


class RunFilter:
    """Which of a topic's messages belong to a run: those whose run id is the run's (a type
    without one passes); the others are counted by topic (the recorder, the simulator's
    status listener and the launcher ignore another run's messages on the same domain)."""

    def __init__(self, run_id: bytes) -> None:
        self.run_id = bytes(run_id)
        self.ignored: dict[str, int] = {}

    def admits(self, topic: str, type_name: str, data: bytes) -> bool:
        reader = run_id_reader(type_name)
        if reader is None:
            return True
        try:
            if reader(data) == self.run_id:
                return True
        except (ValueError, struct.error):
            pass  # malformed: not this run's either
        self.ignored[topic] = self.ignored.get(topic, 0) + 1
        return False

    @property
    def total(self) -> int:
        return sum(self.ignored.values())

    def summary(self) -> str:
        if not self.ignored:
            return "no message of another run"
        by_topic = ", ".join(f"{topic} {n}" for topic, n in sorted(self.ignored.items()))
        return f"ignored {self.total} messages of another run ({by_topic})"


def stamp_fields(t: float) -> dict[str, int]:
    """Simulation time t (s) as the header stamp's fields of an encoded message."""
    sec, nanosec = stamp_parts(t)
    return {STAMP_SEC: sec, STAMP_NANOSEC: nanosec}


@cache
def message_encoder(type_name: str) -> Callable[[dict[str, Any]], bytes]:
    """Whole messages as CDR bytes, {dotted field path: value} -> bytes: for the messages sent
    every step besides the lockstep's (snapshot, statuses), whose arrays vary; an rclpy
    message object of them costs more to build and serialize than the step's plant."""
    return compile_encoder(type_name, definitions(type_name))


def snapshot_bytes(snap, u_applied: np.ndarray, machine_buses: np.ndarray,
                   run_id: bytes) -> bytes:
    """spm_sim.simulator.Snapshot -> SystemSnapshot as CDR bytes; u = the input held over the
    coming step."""
    return message_encoder(SNAPSHOT_TYPE)({
        **stamp_fields(snap.t), RUN_ID: run_id, "step": snap.step,
        "bus_numbers": snap.bus_numbers,
        "machine_buses": machine_buses, "bus_v": snap.bus_v, "bus_theta": snap.bus_theta,
        "delta": snap.delta, "omega": snap.omega, "p_e": snap.p_e, "q_e": snap.q_e,
        "e_q_prime": snap.e_q_prime, "e_d_prime": snap.e_d_prime, "e_fd": snap.e_fd,
        "u": u_applied, "active_event": snap.active_event})


def _check_slots(type_name: str, slots: tuple[str, ...], known: set[str]) -> None:
    unknown = [s for s in slots if s not in known]
    if unknown:
        raise SchemaError(f"{type_name}: no value for the fields {unknown} (spm_runtime.wire "
                          "must be told where they come from)")


class MeasurementEncoder:
    """Every machine's MachineMeasurement as CDR bytes, from a MeasurementSet, each tagged with
    its machine's key of the run: one fixed layout per machine (its frame id,
    index, bus and the run id are constants of the image)."""

    def __init__(self, buses, keys: RunKeys) -> None:
        self.run_id = bytes(keys.run_id)
        machines = MachineId.all(len(buses))
        self.signers = [keys.signer(machine) for machine in machines]
        self.heads = [(int(m), int(bus)) for m, bus in zip(machines, buses, strict=True)]
        self.layouts = [
            FixedLayout(MEASUREMENT_TYPE, {FRAME_ID: m.name, "machine_index": index,
                                           "bus": bus, RUN_ID: self.run_id},
                        definitions(MEASUREMENT_TYPE))
            for m, (index, bus) in zip(machines, self.heads, strict=True)]
        slots = self.layouts[0].slots
        _check_slots(MEASUREMENT_TYPE, slots,
                     {STAMP_SEC, STAMP_NANOSEC, "step", AUTH_TAG, *LocalMeasurement.QUANTITIES})
        # each slot: an index into the machine's row of quantities, or a per-sample value
        self._quantity = [LocalMeasurement.QUANTITIES.index(s)
                          if s in LocalMeasurement.QUANTITIES else None for s in slots]
        self._tag = slots.index(AUTH_TAG)
        self._slots = slots

    def encode(self, meas: MeasurementSet, rows: list[list[float]] | None = None
               ) -> list[bytes]:
        """rows: quantity_rows(meas), when the caller has them already."""
        sec, nanosec = stamp_parts(meas.t)
        common = {STAMP_SEC: sec, STAMP_NANOSEC: nanosec, "step": meas.step}
        template = [common.get(s) for s in self._slots]
        where = [(k, q) for k, q in enumerate(self._quantity) if q is not None]
        if rows is None:
            rows = quantity_rows(meas)
        out = []
        step, tag_at = meas.step, self._tag
        for layout, row, signer, (index, bus) in zip(self.layouts, rows, self.signers,
                                                     self.heads, strict=True):
            for k, q in where:
                template[k] = row[q]
            template[tag_at] = signer.sample_tag(index, bus, step, sec, nanosec, row)
            out.append(layout.encode(*template))
        return out

    def encode_untagged(self, meas: MeasurementSet, rows: list[list[float]]) -> list[bytes]:
        """The same images with an all-zero tag (the benchmark's peer: what a step cost
        before the samples were tagged, scripts/bench_transport.py)."""
        sec, nanosec = stamp_parts(meas.t)
        common = {STAMP_SEC: sec, STAMP_NANOSEC: nanosec, "step": meas.step,
                  AUTH_TAG: bytes(32)}
        template = [common.get(s) for s in self._slots]
        where = [(k, q) for k, q in enumerate(self._quantity) if q is not None]
        out = []
        for layout, row in zip(self.layouts, rows, strict=True):
            for k, q in where:
                template[k] = row[q]
            out.append(layout.encode(*template))
        return out


def quantity_rows(meas: MeasurementSet) -> list[list[float]]:
    """Each machine's LocalMeasurement.QUANTITIES, as Python floats."""
    return np.column_stack([getattr(meas, q) for q in LocalMeasurement.QUANTITIES]).tolist()


class OutgoingSample:
    """One step's measurements as the simulator sends them, each made when first needed:
    every machine's CDR bytes (``sample[j]``; all encoded at once), or for a controller node
    of this process on a direct route (spm_runtime.routes) ``local(j)``, the (LocalMeasurement,
    run id) that MeasurementDecoder reads from those bytes: the same values, the time the
    stamp's (rounded to ns)."""

    def __init__(self, encoder: MeasurementEncoder, meas: MeasurementSet) -> None:
        self.encoder, self.meas = encoder, meas
        self._images: list[bytes] | None = None
        self._rows: list[list[float]] | None = None
        self._t = stamp_seconds(*stamp_parts(meas.t))

    def __getitem__(self, j: int) -> bytes:
        if self._images is None:
            self._images = self.encoder.encode(self.meas, self._quantity_rows())
        return self._images[j]

    def local(self, j: int) -> tuple[LocalMeasurement, bytes]:
        machine, bus = self.encoder.heads[j]
        return LocalMeasurement(machine, bus, self.meas.step, self._t,
                                *self._quantity_rows()[j]), self.encoder.run_id

    def _quantity_rows(self) -> list[list[float]]:
        """Made once, for the images and the values alike (a recorded composed step needs
        both)."""
        if self._rows is None:
            self._rows = quantity_rows(self.meas)
        return self._rows


class MeasurementDecoder:
    """CDR bytes of a MachineMeasurement -> ReceivedSample (the sample, its run id, stamp and
    tag, for the controller's check; any sender: the simulator's layout is learnt, anything
    else is read by the general decoder)."""

    def __init__(self) -> None:
        self.reader = ScalarReader(MEASUREMENT_TYPE, definitions(MEASUREMENT_TYPE))
        slots = self.reader.slots
        _check_slots(MEASUREMENT_TYPE, slots, {STAMP_SEC, STAMP_NANOSEC, "machine_index", "bus",
                                               "step", RUN_ID, AUTH_TAG,
                                               *LocalMeasurement.QUANTITIES})
        self._run_id = slots.index(RUN_ID)
        self._auth_tag = slots.index(AUTH_TAG)
        self._stamp = operator.itemgetter(slots.index(STAMP_SEC), slots.index(STAMP_NANOSEC))
        self._head = operator.itemgetter(*(slots.index(n) for n in ("machine_index", "bus",
                                                                     "step")))
        self._quantities = operator.itemgetter(
            *(slots.index(n) for n in LocalMeasurement.QUANTITIES))

    def decode(self, data: bytes) -> ReceivedSample:
        values = self.reader.read(data)
        sec, nanosec = self._stamp(values)
        quantities = self._quantities(values)
        return ReceivedSample(
            LocalMeasurement(*self._head(values), stamp_seconds(sec, nanosec), *quantities),
            values[self._run_id], sec, nanosec, quantities, values[self._auth_tag])


class CommandEncoder:
    """One controller's ExcitationCommand as CDR bytes, tagged with its machine's key: its
    machine, kind, name and run id are constants of the image; stamp, step, u, status, the
    rejection count and the tag vary."""

    def __init__(self, machine: MachineId, kind: str, controller_id: str,
                 signer: CommandSigner) -> None:
        self.machine, self.signer = machine, signer
        self.layout = FixedLayout(COMMAND_TYPE, {
            FRAME_ID: machine.name, "machine_index": int(machine), "controller_kind": kind,
            "controller_id": controller_id, RUN_ID: signer.run_id}, definitions(COMMAND_TYPE))
        _check_slots(COMMAND_TYPE, self.layout.slots, set(self.VALUES))
        self._in_slot_order = operator.itemgetter(*(self.VALUES.index(s)
                                                    for s in self.layout.slots))

    # encode's values in this order, the tag last
    VALUES = (STAMP_SEC, STAMP_NANOSEC, "step", "u", "status", "rejected_inputs", AUTH_TAG)

    def encode(self, *, sec: int, nanosec: int, step: int, u: float, status: int,
               rejected_inputs: int) -> bytes:
        """sec, nanosec: the answered measurement's stamp; the tag is computed here."""
        tag = self.signer.tag(self.machine, step, u, status)
        return self.layout.encode(*self._in_slot_order(
            (sec, nanosec, step, u, status, rejected_inputs, tag)))


class OwnCommand(NamedTuple):
    """A command as a controller node hands it to the simulator node of its own process on a
    direct route (spm_runtime.routes): the values its CDR bytes would carry that the
    simulator's gate uses, and how to make those bytes (tag included) when it records."""

    step: int
    u: float
    status: int
    image: Callable[[], bytes]


class CommandDecoder:
    """CDR bytes of an ExcitationCommand -> (machine_index, step, u, status, run_id,
    auth_tag); one per topic, so each sender's layout is learnt once."""

    FIELDS = ("machine_index", "step", "u", "status", RUN_ID, AUTH_TAG)

    def __init__(self) -> None:
        self.reader = ScalarReader(COMMAND_TYPE, definitions(COMMAND_TYPE))
        self._pick = operator.itemgetter(*(self.reader.slots.index(n) for n in self.FIELDS))

    def decode(self, data: bytes) -> tuple[int, int, float, int, bytes, bytes]:
        return self._pick(self.reader.read(data))
