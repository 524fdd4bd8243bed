"""The spm_msgs interface package: imports, field ranges, serialized sizes, a real round trip."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from spm_msgs.msg import (
    ControllerStatus,
    ExcitationCommand,
    MachineMeasurement,
    ScenarioEvent,
    SimulatorStatus,
    SystemSnapshot,
)

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from ros_peer import as_dict, sample  # noqa: E402


def test_every_message_type_imports_and_has_its_contract_fields():
    measurement_fields = set(MachineMeasurement.get_fields_and_field_types())
    assert {"v_t", "delta_rel", "omega", "p_e", "q_e", "e_q_prime", "e_fd", "step",
            "machine_index", "bus", "header"} <= measurement_fields
    assert {"u", "step", "machine_index", "controller_kind", "status"} <= set(
        ExcitationCommand.get_fields_and_field_types())
    assert {"bus_v", "bus_theta", "omega", "q_e", "e_fd", "p_e", "delta", "active_event"} <= set(
        SystemSnapshot.get_fields_and_field_types())
    assert SimulatorStatus.STATE_DIVERGED != SimulatorStatus.STATE_DONE
    assert ScenarioEvent.get_fields_and_field_types()["kind"] == "string"
    assert ControllerStatus.get_fields_and_field_types()["estimates"] == "sequence<double>"


def test_measurement_round_trips_through_cdr_with_full_precision():
    m = sample()
    back = deserialize_message(serialize_message(m), MachineMeasurement)
    assert as_dict(back) == as_dict(m)


def test_measurement_serialized_size_is_small_and_fixed():
    size = len(serialize_message(sample()))
    # header (8 stamp + 4+11 frame_id) + 2 + 4 + 8 + run id 16 + 7 doubles + tag 32, with CDR
    # alignment
    assert 130 <= size <= 170
    m = sample()
    m.v_t = 2.0
    assert len(serialize_message(m)) == size


def test_snapshot_of_118_buses_and_54_machines_is_a_few_kilobytes():
    s = SystemSnapshot()
    s.bus_numbers = list(range(1, 119))
    s.bus_v = [1.0] * 118
    s.bus_theta = [0.1] * 118
    s.machine_buses = list(range(54))
    for name in ("delta", "omega", "p_e", "q_e", "e_q_prime", "e_d_prime", "e_fd", "u"):
        setattr(s, name, [0.5] * 54)
    size = len(serialize_message(s))
    assert 118 * (8 * 2 + 4) + 54 * (8 * 8 + 4) < size < 8000


def test_out_of_range_machine_index_is_refused_when_field_checks_are_on():
    # rosidl's Python setters check ranges only with ROS_PYTHON_CHECK_FIELDS=1 (off by default
    # since Jazzy); without it 65536 silently wraps to 0 on the wire, which is why the
    # simulator validates every command's machine index against its topic.
    code = (
        "from spm_msgs.msg import MachineMeasurement as M\n"
        "try:\n    M(machine_index=65536)\nexcept AssertionError as e:\n    print('refused', e)\n"
    )
    env = {**os.environ, "ROS_PYTHON_CHECK_FIELDS": "1"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=60)
    assert "refused" in out.stdout and "machine_index" in out.stdout, out.stderr
    wrapped = deserialize_message(serialize_message(MachineMeasurement(machine_index=65536)),
                                  MachineMeasurement)
    assert wrapped.machine_index == 0


def test_nan_is_representable_so_receivers_must_validate():
    m = MachineMeasurement(v_t=math.nan)
    back = deserialize_message(serialize_message(m), MachineMeasurement)
    assert math.isnan(back.v_t)


def test_command_status_constants_are_distinct():
    values = {ExcitationCommand.STATUS_OK, ExcitationCommand.STATUS_HELD,
              ExcitationCommand.STATUS_ZERO, ExcitationCommand.STATUS_NOT_READY}
    assert len(values) == 4


@pytest.mark.ros
def test_message_crosses_between_two_processes(ros_env, processes):
    topic = "/machine_54/measurement"
    processes.start([sys.executable, str(HERE / "ros_peer.py"), "pub", topic], ros_env)
    sub = processes.start([sys.executable, str(HERE / "ros_peer.py"), "sub", topic], ros_env)
    out, err = sub.communicate(timeout=60)
    assert sub.returncode == 0, err
    assert json.loads(out.strip().splitlines()[-1]) == as_dict(sample())
