"""The lockstep's CDR bytes (spm_runtime.cdr fixed layouts, spm_runtime.wire): what the
simulator and the controllers put on the wire decodes, with rclpy's own deserializer and with
mcap_ros2's (independent), to the values they meant; what rclpy serializes, they read back."""

from __future__ import annotations

import functools
import importlib
import math
import struct

import numpy as np
import pytest
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic
from rclpy.serialization import deserialize_message, serialize_message
from spm_msgs.msg import ExcitationCommand, MachineMeasurement, SystemSnapshot

from spm_runtime.auth import NO_RUN_ID, NO_TAG, RunKeys
from spm_runtime.cdr import FixedLayout, ScalarReader, message_definitions, parse_fields
from spm_runtime.mcap_format import DELIMITER, SchemaError, ros2msg_schema, split_type_name
from spm_runtime.wire import (
    CommandDecoder,
    CommandEncoder,
    MeasurementDecoder,
    MeasurementEncoder,
    OutgoingSample,
    RunFilter,
    message_encoder,
    run_id_reader,
    snapshot_bytes,
)
from spm_sim.interface import (
    COMMAND_TYPE,
    CONTROLLER_STATUS_TYPE,
    EVENT_TYPE,
    MEASUREMENT_TYPE,
    SNAPSHOT_TYPE,
    STATUS_TYPE,
    MachineId,
    stamp_parts,
)
from spm_sim.measurement import LocalMeasurement, MeasurementSet

QUANTITIES = LocalMeasurement.QUANTITIES


def measurement_set(rng: np.random.Generator, m: int, step: int, t: float) -> MeasurementSet:
    return MeasurementSet(step=step, t=t, buses=rng.integers(1, 119, m),
                          **{q: rng.standard_normal(m) * 3 for q in QUANTITIES})


@pytest.mark.parametrize("m", [1, 54, 120])  # 120: three-digit machine names
def test_measurement_bytes_decode_with_rclpy_to_the_values_sent(m):
    rng = np.random.default_rng(m)
    meas = measurement_set(rng, m, step=2**40 + 3, t=12.34)
    keys = RunKeys.fresh()
    sent = MeasurementEncoder(meas.buses, keys).encode(meas)
    sec, nanosec = stamp_parts(meas.t)
    for j, data in enumerate(sent):
        msg = deserialize_message(data, MachineMeasurement)
        machine = MachineId.from_position(j)
        assert msg.header.frame_id == machine.name
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (sec, nanosec)
        assert (msg.machine_index, msg.bus, msg.step) == (machine, meas.buses[j], meas.step)
        assert bytes(msg.run_id) == keys.run_id
        for q in QUANTITIES:
            assert getattr(msg, q) == getattr(meas, q)[j]  # float64 bits unchanged
        # tagged with the machine's key over the fields as rclpy reads them
        assert keys.signer(machine).sample_valid(
            msg.machine_index, msg.bus, msg.step, sec, nanosec,
            [getattr(msg, q) for q in QUANTITIES], bytes(msg.auth_tag))
        other = keys.signer(MachineId.from_position((j + 1) % m))  # another machine's key
        assert m == 1 or not other.sample_valid(
            msg.machine_index, msg.bus, msg.step, sec, nanosec,
            [getattr(msg, q) for q in QUANTITIES], bytes(msg.auth_tag))


def test_measurement_bytes_decode_with_mcap_ros2_and_match_rclpy_serialization():
    rng = np.random.default_rng(7)
    meas = measurement_set(rng, 3, step=5, t=0.05)
    data = MeasurementEncoder(meas.buses, RunKeys.fresh()).encode(meas)[2]
    decoded = generate_dynamic(MEASUREMENT_TYPE, ros2msg_schema(MEASUREMENT_TYPE))[
        MEASUREMENT_TYPE](data)
    assert decoded.machine_index == 3 and decoded.v_t == meas.v_t[2]
    again = serialize_message(deserialize_message(data, MachineMeasurement))
    assert len(again) == len(data)  # same layout as rclpy's own serializer


def test_the_controller_reads_the_simulators_bytes_and_anybodys_messages():
    rng = np.random.default_rng(3)
    meas = measurement_set(rng, 9, step=17, t=0.17)
    decoder = MeasurementDecoder()
    keys = RunKeys.fresh()
    got = decoder.decode(MeasurementEncoder(meas.buses, keys).encode(meas)[8])
    assert got.measurement == meas.local(8) and got.run_id == keys.run_id
    assert got.tag == keys.signer(9).sample_tag(9, meas.buses[8], 17, *stamp_parts(0.17),
                                                got.quantities)
    # a message from another sender (rclpy, empty frame id, padding uninitialised): same values
    msg = MachineMeasurement(machine_index=9, bus=4, step=18, v_t=1.5, delta_rel=-0.25,
                             omega=math.inf, p_e=2.0, q_e=-1.0, e_q_prime=1.125, e_fd=math.nan)
    msg.header.stamp.sec, msg.header.stamp.nanosec = 0, 180_000_000
    other, other_run, *_, tag = decoder.decode(serialize_message(msg))
    assert other_run == NO_RUN_ID and tag == bytes(32)  # it carries none
    assert (other.machine_index, other.bus, other.step, other.t) == (9, 4, 18, 0.18)
    assert other.omega == math.inf and math.isnan(other.e_fd) and other.v_t == 1.5
    assert decoder.reader.learnt == 2  # each sender's layout learnt once
    decoder.decode(serialize_message(msg))
    assert decoder.reader.learnt == 2


@pytest.mark.parametrize("t", [0.17, 12.345678901234, 1e-10])  # times a ns stamp rounds
def test_a_sample_handed_over_directly_is_what_its_bytes_decode_to(t):
    """Composed runs' direct routes hand a controller node OutgoingSample.local(j) instead of
    the bytes: the same (LocalMeasurement, run id), bit for bit, NaN and infinities too."""
    rng = np.random.default_rng(5)
    meas = measurement_set(rng, 54, step=17, t=t)
    meas.omega[3], meas.e_fd[4], meas.p_e[5] = math.nan, math.inf, -0.0
    keys = RunKeys.fresh()
    run_id = keys.run_id
    sample = OutgoingSample(MeasurementEncoder(meas.buses, keys), meas)
    decoder = MeasurementDecoder()
    for j in range(54):
        handed, handed_run = sample.local(j)
        decoded, decoded_run, *_ = decoder.decode(sample[j])
        assert handed_run == decoded_run == run_id
        assert struct.pack("<3qd7d", handed.machine_index, handed.bus, handed.step, handed.t,
                           *(getattr(handed, q) for q in QUANTITIES)) == struct.pack(
            "<3qd7d", decoded.machine_index, decoded.bus, decoded.step, decoded.t,
            *(getattr(decoded, q) for q in QUANTITIES))
        assert type(handed.machine_index) is type(decoded.machine_index) is int


def test_command_bytes_decode_with_rclpy_and_the_simulator_reads_them():
    machine = MachineId(7)
    keys = RunKeys.fresh()
    encoder = CommandEncoder(machine, "aec", machine.controller_node, keys.signer(7))
    data = encoder.encode(sec=3, nanosec=10_000_000, step=301, u=-0.0123456789, status=1,
                          rejected_inputs=4)
    msg = deserialize_message(data, ExcitationCommand)
    assert (msg.machine_index, msg.step, msg.u, msg.status, msg.rejected_inputs) == (
        7, 301, -0.0123456789, 1, 4)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 10_000_000)
    assert msg.header.frame_id == "machine_07" and msg.controller_kind == "aec"
    assert msg.controller_id == "/machine_07/controller"
    tag = keys.signer(7).tag(7, 301, -0.0123456789, 1)
    assert bytes(msg.run_id) == keys.run_id and bytes(msg.auth_tag) == tag
    decoder = CommandDecoder()
    assert decoder.decode(data) == (7, 301, -0.0123456789, 1, keys.run_id, tag)
    # an intruder's command (rclpy message, other strings): read as what it says
    forged = ExcitationCommand(machine_index=5, step=302, u=0.5, controller_kind="intruder")
    assert decoder.decode(serialize_message(forged)) == (5, 302, 0.5, 0, NO_RUN_ID, NO_TAG)
    assert decoder.decode(data) == (7, 301, -0.0123456789, 1, keys.run_id, tag)


def test_malformed_bytes_are_an_error_not_a_value():
    decoder = CommandDecoder()
    data = CommandEncoder(MachineId(1), "none", "/machine_01/controller",
                          RunKeys.fresh().signer(1)).encode(
        sec=0, nanosec=0, step=0, u=0.0, status=0, rejected_inputs=0)
    decoder.decode(data)  # layout learnt
    for bad in (data[:20], b"\x01\x00\x00\x00" + data[4:], b""):
        with pytest.raises((ValueError, struct.error, IndexError)):
            decoder.decode(bad)


def test_the_layout_comes_from_the_definition_fields_added_later_fit():
    """A definition with more fields (a string, a 32-byte digest) gets its layout from the
    text alone; mcap_ros2 decodes what it encodes."""
    texts = message_definitions(COMMAND_TYPE)
    texts[COMMAND_TYPE] += "string note\nuint8[32] tag\nfloat32 margin\n"
    layout = FixedLayout(COMMAND_TYPE, {"header.frame_id": "machine_02", "controller_kind": "rnc",
                                        "controller_id": "/machine_02/controller",
                                        "note": "3f2a"}, texts)
    assert layout.slots[-4:] == ("run_id", "auth_tag", "tag", "margin")
    values = {"header.stamp.sec": 1, "header.stamp.nanosec": 2, "machine_index": 2, "step": 9,
              "u": 0.25, "status": 0, "rejected_inputs": 1, "run_id": bytes(range(16)),
              "auth_tag": bytes(range(1, 33)), "tag": bytes(range(32)), "margin": 0.5}
    data = layout.encode(*(values[s] for s in layout.slots))
    schema = texts[COMMAND_TYPE] + "".join(
        f"\n{DELIMITER}\nMSG: {name.replace('/msg/', '/')}\n{text}"
        for name, text in texts.items() if name != COMMAND_TYPE)
    decoded = generate_dynamic(COMMAND_TYPE, schema)[COMMAND_TYPE](data)
    assert decoded.note == "3f2a" and bytes(decoded.tag) == bytes(range(32))
    assert decoded.margin == 0.5 and decoded.u == 0.25 and decoded.step == 9
    assert layout.decode(data) == tuple(values[s] for s in layout.slots)
    encoded = serialize_dynamic(COMMAND_TYPE, schema)[COMMAND_TYPE](
        {**{k: v for k, v in values.items() if "." not in k}, "tag": list(range(32)),
         "run_id": list(range(16)), "auth_tag": list(range(1, 33)),
         "header": {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": "machine_02"},
         "controller_kind": "rnc", "controller_id": "/machine_02/controller",
         "note": "3f2a"})
    assert layout.decode(encoded) == tuple(values[s] for s in layout.slots)
    reader = ScalarReader(COMMAND_TYPE, texts)
    assert reader.read(encoded) == tuple(values[s] for s in layout.slots)


def test_a_layout_needs_every_variable_length_field_and_only_real_fields():
    with pytest.raises(SchemaError, match="variable length"):
        FixedLayout(MEASUREMENT_TYPE, {})
    with pytest.raises(SchemaError, match="no fields"):
        FixedLayout(MEASUREMENT_TYPE, {"header.frame_id": "x", "voltage": 1.0})


INT_RANGES = {"uint8": (0, 2**8), "uint16": (0, 2**16), "uint32": (0, 2**32),
              "uint64": (0, 2**64), "int32": (-2**31, 2**31), "int64": (-2**63, 2**63)}


def random_values(rng: np.random.Generator, texts: dict[str, str], typ: str,
                  prefix: str = "") -> dict:
    """Every field of a message type, by dotted path, at random (arrays of 0-118 elements)."""
    out: dict = {}
    for f in parse_fields(texts[typ], split_type_name(typ)[0]):
        path = prefix + f.name
        if f.type == "string":
            out[path] = "".join(rng.choice(list("abc é_/Ω"), rng.integers(0, 12)))
            continue
        if f.type not in INT_RANGES and f.type not in ("float64", "float32"):
            out.update(random_values(rng, texts, f.type, path + "."))
            continue
        n = None if f.array is None else f.array if f.array > 0 else \
            int(rng.choice([0, 1, 5, 118]))  # a fixed-size array (run_id) has its size
        if f.type.startswith("float"):
            value = rng.standard_normal(n) * 1e3
        else:
            low, high = INT_RANGES[f.type]
            value = rng.integers(low, high, n, dtype=np.uint64 if low == 0 else np.int64)
        out[path] = value if f.array is not None else np.asarray(value).item()
    return out


def nested(flat: dict) -> dict:
    out: dict = {}
    for path, value in flat.items():
        *parents, name = path.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[name] = value.tolist() if isinstance(value, np.ndarray) else value
    return out


@pytest.mark.parametrize("type_name", [SNAPSHOT_TYPE, STATUS_TYPE, CONTROLLER_STATUS_TYPE,
                                       EVENT_TYPE])
def test_whole_message_bytes_are_mcap_ros2s_bytes_and_rclpy_reads_the_values(type_name):
    """Oracles: mcap_ros2's serializer (the same bytes) and rclpy's deserializer (the same
    values, field by field)."""
    texts = message_definitions(type_name)
    schema = ros2msg_schema(type_name)
    package, _, name = type_name.split("/")
    message_type = getattr(importlib.import_module(f"{package}.msg"), name)
    rng = np.random.default_rng(len(type_name))
    for _ in range(5):
        values = random_values(rng, texts, type_name)
        data = message_encoder(type_name)(values)
        assert data == serialize_dynamic(type_name, schema)[type_name](nested(values))
        msg = deserialize_message(data, message_type)
        for path, value in values.items():
            got = functools.reduce(getattr, path.split("."), msg)
            if isinstance(value, np.ndarray):
                assert np.array_equal(np.asarray(got), value), path
            else:
                assert got == value, path
    # left-out fields are their defaults; a field the type does not have is an error
    data = message_encoder(type_name)({})
    assert deserialize_message(data, message_type) == message_type()
    with pytest.raises(SchemaError, match="no fields"):
        message_encoder(type_name)({"header.stamp.sec": 1, "no_such_field": 2.0})


def test_the_snapshot_sent_each_step_reads_back_as_the_simulators_snapshot():
    from spm_sim.scenario import load_scenario
    from spm_sim.simulator import Simulator
    sim = Simulator(load_scenario("s2_fault_bus1"))
    snap = sim.snapshot()
    u = np.linspace(-0.1, 0.1, len(sim.machine_buses))
    run_id = RunKeys.fresh().run_id
    data = snapshot_bytes(snap, u, sim.machine_buses, run_id)
    msg = deserialize_message(data, SystemSnapshot)
    assert msg.step == snap.step and msg.active_event == snap.active_event
    assert bytes(msg.run_id) == run_id == run_id_reader(SNAPSHOT_TYPE)(data)
    assert np.array_equal(msg.bus_v, snap.bus_v) and np.array_equal(msg.e_fd, snap.e_fd)
    assert np.array_equal(msg.machine_buses, sim.machine_buses) and np.array_equal(msg.u, u)


@pytest.mark.parametrize("frame_id", ["", "machine_07", "x" * 13])
def test_the_run_id_is_read_from_any_message_without_decoding_it(frame_id):
    """The recorder's run filter reads run_id at the offset the fields before it give (the
    frame id's length, the alignment); the same bytes rclpy puts there, for every type."""
    from spm_msgs.msg import ControllerStatus, ScenarioEvent, SimulatorStatus
    run_id = RunKeys.fresh().run_id
    for msg_type, type_name in ((SystemSnapshot, SNAPSHOT_TYPE), (ScenarioEvent, EVENT_TYPE),
                                (SimulatorStatus, STATUS_TYPE),
                                (ControllerStatus, CONTROLLER_STATUS_TYPE),
                                (MachineMeasurement, MEASUREMENT_TYPE),
                                (ExcitationCommand, COMMAND_TYPE)):
        msg = msg_type(run_id=list(run_id))
        msg.header.frame_id = frame_id
        data = serialize_message(msg)
        assert run_id_reader(type_name)(data) == run_id, type_name
    assert run_id_reader("rosgraph_msgs/msg/Clock") is None
    runs = RunFilter(run_id)
    other = serialize_message(SystemSnapshot(run_id=list(RunKeys.fresh().run_id)))
    assert runs.admits("/grid/snapshot", SNAPSHOT_TYPE, serialize_message(
        SystemSnapshot(run_id=list(run_id))))
    assert not runs.admits("/grid/snapshot", SNAPSHOT_TYPE, other)
    assert not runs.admits("/grid/snapshot", SNAPSHOT_TYPE, other[:10])  # malformed
    assert runs.ignored == {"/grid/snapshot": 2} and "ignored 2 messages" in runs.summary()
