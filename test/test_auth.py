"""Authenticated commands without ROS: keys, tags, key files (spm_runtime.auth) and the
simulator's admission of commands (spm_runtime.lockstep.CommandGate), checked against the
standard library's HMAC-SHA256 computed here independently (RFC 2104 construction)."""

from __future__ import annotations

import hashlib
import hmac
import math
import os
import struct
from pathlib import Path

import numpy as np
import pytest

from aec_node.settings import read_parameters_file
from spm_runtime.auth import (
    KeyFileError,
    MachineKey,
    RunKeys,
    Sha256Mac,
    command_bytes,
    machine_key_path,
    main,
    read_key_file,
    run_key_file,
    write_key_file,
)
from spm_runtime.lockstep import REPLAY_WINDOW_STEPS, CommandGate, Verdict, input_limits
from spm_sim import interface
from spm_sim.paths import config_dir


def rfc2104_hmac_sha256(key: bytes, message: bytes) -> bytes:
    """HMAC from its definition (RFC 2104) on hashlib's SHA-256, not through hmac."""
    block = 64
    key = key.ljust(block, b"\0")
    inner = hashlib.sha256(bytes(k ^ 0x36 for k in key) + message).digest()
    return hashlib.sha256(bytes(k ^ 0x5C for k in key) + inner).digest()


def test_machine_keys_and_tags_are_hmac_sha256_of_the_documented_bytes():
    keys = RunKeys.fresh()
    key7 = keys.machine_key(7)
    assert key7 == rfc2104_hmac_sha256(keys.secret, keys.run_id + b"\x00\x07")
    assert len({keys.machine_key(j) for j in range(1, 55)}) == 54
    fields = struct.pack(">HQdB", 7, 301, -0.0123, 1) + keys.run_id
    assert command_bytes(7, 301, -0.0123, 1, keys.run_id) == fields
    tag = keys.signer(7).tag(7, 301, -0.0123, 1)
    assert tag == rfc2104_hmac_sha256(key7, fields) and len(tag) == 32
    signer = keys.signer(7)
    assert signer.valid(7, 301, -0.0123, 1, tag)
    for other in ((7, 302, -0.0123, 1), (7, 301, -0.0124, 1), (7, 301, -0.0123, 0),
                  (8, 301, -0.0123, 1)):
        assert not signer.valid(*other, tag)
    assert not RunKeys.fresh().signer(7).valid(7, 301, -0.0123, 1, tag)  # another run


# RFC 4231, section 4: test cases 1, 2 and 6 (HMAC-SHA-256), the last with a key longer
# than SHA-256's block
RFC4231 = [
    (b"\x0b" * 20, b"Hi There",
     "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7"),
    (b"Jefe", b"what do ya want for nothing?",
     "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"),
    (b"\xaa" * 131, b"Test Using Larger Than Block-Size Key - Hash Key First",
     "60e431591ee0b67f0d8a26aacbf5b77f8e0bc6213728c5140546040f0ee37f54"),
]


@pytest.mark.parametrize(("key", "message", "expected"), RFC4231)
def test_the_tag_function_is_hmac_sha256_rfc4231_vectors(key, message, expected):
    assert Sha256Mac(key).digest(message).hex() == expected


def test_the_tag_function_is_the_standard_librarys_hmac_for_any_key_and_message():
    rng = np.random.default_rng(4231)
    for size in (0, 1, 31, 32, 63, 64, 65, 200):
        key = rng.bytes(size)
        mac = Sha256Mac(key)
        for length in (0, 43, 64, 1000):
            message = rng.bytes(length)
            assert mac.digest(message) == hmac.digest(key, message, "sha256")
            assert mac.digest(message) == mac.digest(message)  # the key's states are reused


def test_a_key_file_is_private_and_read_back(tmp_path: Path):
    keys = RunKeys.fresh()
    path = write_key_file(tmp_path / "run.key", keys)
    assert os.stat(path).st_mode & 0o777 == 0o600
    assert read_key_file(path) == keys
    with pytest.raises(FileExistsError):
        write_key_file(path, RunKeys.fresh())  # never overwritten
    os.chmod(path, 0o644)
    with pytest.raises(KeyFileError, match="chmod 600"):
        read_key_file(path)
    bad = tmp_path / "bad.key"
    bad.write_text("{not json")
    bad.chmod(0o600)
    with pytest.raises(KeyFileError, match="not a key file"):
        read_key_file(bad)
    with pytest.raises(KeyFileError, match="required"):
        read_key_file("")
    with pytest.raises(KeyFileError, match="No such file"):
        read_key_file(tmp_path / "missing.key")


def test_the_key_file_command_makes_a_usable_file(tmp_path: Path):
    path = tmp_path / "mine.key"
    assert main(["new", str(path)]) == 0
    assert len(read_key_file(path).run_id) == 16
    assert main(["new", str(path)]) == 2  # exists: refused


def test_a_machine_key_file_holds_one_machines_key_and_signs_for_it_only(tmp_path: Path):
    """What a controller (or another host of a deployment) holds: its machine's key and the
    run id, no secret; its tags are the run's tags; the simulator refuses such a file."""
    run_key = tmp_path / "run.key"
    assert main(["new", str(run_key)]) == 0
    keys = read_key_file(run_key)
    assert main(["machines", str(run_key), str(tmp_path / "east"), "--machines", "1-3", "7"]) == 0
    files = sorted(p.name for p in (tmp_path / "east").iterdir())
    assert files == ["machine_01.key", "machine_02.key", "machine_03.key", "machine_07.key"]
    assert os.stat(tmp_path / "east").st_mode & 0o777 == 0o700
    path = machine_key_path(tmp_path / "east", 7)
    assert os.stat(path).st_mode & 0o777 == 0o600
    assert keys.secret.hex() not in path.read_text()
    mine = read_key_file(path)
    assert isinstance(mine, MachineKey) and (mine.run_id, mine.machine) == (keys.run_id, 7)
    assert mine.signer(7).tag(7, 5, 0.01, 0) == keys.signer(7).tag(7, 5, 0.01, 0)
    with pytest.raises(KeyFileError, match="machine 7's key"):
        mine.signer(8)
    with pytest.raises(KeyFileError, match="the simulator needs the run's key file"):
        run_key_file(path)
    assert main(["machines", str(run_key), str(tmp_path / "x"), "--machines", "3-1"]) == 2
    assert main(["machines", str(path), str(tmp_path / "y"), "--machines", "1"]) == 2


M = 3


def gate(limit: float = 0.1) -> tuple[CommandGate, RunKeys]:
    keys = RunKeys.fresh()
    return CommandGate(keys, np.full(M, limit)), keys


def command(keys: RunKeys, machine: int, step: int, u: float, status: int = 0):
    return (machine, step, u, status, keys.run_id, keys.signer(machine).tag(machine, step, u,
                                                                            status))


def test_the_first_valid_command_is_applied_and_its_copies_are_duplicates():
    g, keys = gate()
    g.open_step()
    genuine = command(keys, 2, 10, 0.05)
    assert g.admit(1, 10, *genuine).verdict is Verdict.APPLY
    assert g.admit(1, 10, *genuine).verdict is Verdict.DUPLICATE
    g.open_step()  # the same step opened again (step 0 when the run starts): taken again
    assert g.admit(1, 10, *genuine).verdict is Verdict.APPLY
    g.open_step()  # step 11: a copy of step 10's command arrives late
    assert g.admit(1, 11, *genuine).verdict is Verdict.DUPLICATE
    assert g.admit(1, 11, *command(keys, 2, 11, 0.04)).verdict is Verdict.APPLY
    assert g.intrusions == 0 and g.take_reports() == []


@pytest.mark.parametrize("case", ["wrong key", "wrong run", "other machine", "future",
                                  "replay", "second different"])
def test_anything_but_the_genuine_command_of_the_step_is_an_intrusion(case):
    g, keys = gate()
    g.open_step()
    other = RunKeys.fresh()
    step = 100
    if case == "wrong key":  # right machine, step and run id, a key of its own
        cmd = (2, step, 0.05, 0, keys.run_id, other.signer(2).tag(2, step, 0.05, 0))
    elif case == "wrong run":
        cmd = command(other, 2, step, 0.05)
    elif case == "other machine":
        cmd = command(keys, 3, step, 0.05)
    elif case == "future":
        cmd = command(keys, 2, step + 1, 0.05)
    elif case == "replay":
        cmd = command(keys, 2, step - REPLAY_WINDOW_STEPS - 1, 0.05)
    else:
        assert g.admit(1, step, *command(keys, 2, step, 0.05)).verdict is Verdict.APPLY
        cmd = command(keys, 2, step, 0.07)
    verdict = g.admit(1, step, *cmd)
    assert verdict.verdict is Verdict.INTRUSION, verdict
    assert g.intrusions == 1 and g.intruded_now == [1]
    (kind, j, text), = g.take_reports()
    assert kind == interface.EVENT_INTRUSION and j == 1 and "machine 2" in text


def test_a_command_handed_over_directly_is_one_command_with_its_tagged_copies():
    """Composed runs' direct routes (admit_own: no tag, the node is in the process) and DDS
    (admit: tagged) can both carry a machine's commands within a step, when an observer comes
    or goes: the copies of one command are duplicates on either path, a different one is an
    intrusion, and the step checks hold for handed-over commands too."""
    g, keys = gate()
    g.open_step()
    assert g.admit_own(1, 10, 10, 0.05, 0).verdict is Verdict.APPLY
    assert g.admit_own(1, 10, 10, 0.05, 0).verdict is Verdict.DUPLICATE
    assert g.admit(1, 10, *command(keys, 2, 10, 0.05)).verdict is Verdict.DUPLICATE
    g.open_step()  # step 11: taken through DDS first, its handed-over copy is a duplicate
    assert g.admit(1, 11, *command(keys, 2, 11, 0.04)).verdict is Verdict.APPLY
    assert g.admit_own(1, 11, 11, 0.04, 0).verdict is Verdict.DUPLICATE
    assert g.admit_own(1, 11, 10, 0.05, 0).verdict is Verdict.DUPLICATE  # step 10's, late
    assert g.intrusions == 0
    assert g.admit_own(1, 11, 11, 0.04, 1).verdict is Verdict.INTRUSION  # another status
    assert g.admit_own(1, 11, 12, 0.04, 0).verdict is Verdict.INTRUSION  # a future step
    assert g.admit_own(1, 11, 11 - REPLAY_WINDOW_STEPS - 1, 0.0, 0).verdict is \
        Verdict.INTRUSION
    assert g.admit_own(2, 11, 11, math.nan, 0).verdict is Verdict.REFUSED
    assert g.admit_own(2, 11, 11, -1.0, 0).u == -0.1  # clamped to the limit
    assert g.intrusions == 3


def test_a_recent_earlier_step_is_a_late_answer_and_u_beyond_the_limit_is_clamped():
    g, keys = gate(limit=0.1)
    g.open_step()
    late = g.admit(0, 50, *command(keys, 1, 48, 0.02))
    assert late.verdict is Verdict.LATE and late.u == 0.02
    big = g.admit(0, 50, *command(keys, 1, 50, -1.0))
    assert big.verdict is Verdict.APPLY and big.u == -0.1
    assert g.clamped == 1 and g.clamped_now == [0]
    g.open_step()
    assert g.admit(0, 51, *command(keys, 1, 51, 0.5)).u == 0.1  # counted, reported once
    reports = g.take_reports()
    assert [r[0] for r in reports] == [interface.EVENT_CLAMPED] and g.clamped == 2
    g.open_step()
    assert g.admit(0, 52, *command(keys, 1, 52, math.nan)).verdict is Verdict.REFUSED


def test_the_plant_limits_are_the_configured_u_max_of_each_machines_controller(tmp_path):
    symmetric = {"limit": {"mode": "symmetric"}}
    document = {"/**": {"ros__parameters": {"aec": {"u_max": 0.1}, "rnc": {"u_max": 0.1},
                                            **symmetric}}}
    assert list(input_limits(document, ["aec", "rnc", "none"])) == [0.1, 0.1, 0.0]
    document = {"/**": {"ros__parameters": {"aec": {"u_max": 0.0}, **symmetric}},
                "/machine_02/controller": {"ros__parameters": {"aec": {"u_max": 0.3}}}}
    assert list(input_limits(document, ["aec", "aec"])) == [math.inf, 0.3]


def test_with_field_forcing_the_plant_limit_is_the_field_circuits_span():
    """The shipped limit (forcing) lets u reach the unit's ceiling from E_fd0: the plant must
    not cut it to u_max (a ROS run would then leave the offline loop)."""
    document = read_parameters_file(config_dir() / "controllers.yaml")
    field = [(0.0, 3.08), (-4.53, 5.64), (0.0, 3.08)]
    limits = input_limits(document, ["aec", "rnc", "none"], field)
    assert list(limits) == [pytest.approx(3.08), pytest.approx(10.17), 0.0]
    with pytest.raises(ValueError, match="field limits"):
        input_limits(document, ["aec"])


def test_the_sizes_are_the_message_definitions():
    """RUN_ID_BYTES and TAG_BYTES restate the .msg arrays (msgs/msg/*.msg): checked here."""
    from spm_runtime.auth import RUN_ID_BYTES, TAG_BYTES
    from spm_runtime.cdr import message_definitions, parse_fields

    def arrays(type_name: str) -> dict[str, int | None]:
        text = message_definitions(type_name)[type_name]
        return {f.name: f.array for f in parse_fields(text, "spm_msgs")}

    command = arrays(interface.COMMAND_TYPE)
    assert command["run_id"] == RUN_ID_BYTES and command["auth_tag"] == TAG_BYTES
    assert arrays(interface.MEASUREMENT_TYPE)["run_id"] == RUN_ID_BYTES


# ----------------------------------------------------------------------------- measurements
def genuine_sample(keys, machine: int = 3, step: int = 40, v_t: float = 1.02):
    from spm_runtime.sample_gate import ReceivedSample
    from spm_sim.measurement import LocalMeasurement
    quantities = (v_t, 0.3, 0.0, 1.1, 0.2, 1.05, 1.8)
    sec, nanosec = 0, step * 10_000_000
    m = LocalMeasurement(machine, 12, step, step * 0.01, *quantities)
    tag = keys.signer(machine).sample_tag(machine, 12, step, sec, nanosec, quantities)
    return ReceivedSample(m, keys.run_id, sec, nanosec, quantities, tag)


def test_a_sample_tag_is_hmac_sha256_of_the_documented_bytes():
    from spm_runtime.auth import measurement_bytes
    keys = RunKeys.fresh()
    quantities = (1.0, 0.25, -0.5, 2.0, 0.125, 1.5, 3.0)
    data = measurement_bytes(7, 100, 2**40, 3, 500, quantities, keys.run_id)
    assert data == struct.pack(">HIQiI7d", 7, 100, 2**40, 3, 500, *quantities) + keys.run_id
    assert len(data) == 94 != len(command_bytes(7, 1, 0.0, 0, keys.run_id))
    assert keys.signer(7).sample_tag(7, 100, 2**40, 3, 500, quantities) == hmac.digest(
        keys.machine_key(7), data, "sha256")


def test_the_sample_gate_passes_the_genuine_sample_and_refuses_the_rest():
    from spm_runtime.sample_gate import REPORT_EVERY_STEPS, SampleGate
    keys = RunKeys.fresh()
    gate = SampleGate(keys.signer(3), 3)
    good = genuine_sample(keys)
    assert gate.refusal(good, None) is None and gate.refusal(good, 45) is None
    other = genuine_sample(RunKeys.fresh())  # validly tagged for another run
    assert "another run's" in gate.refusal(other, 45)
    tampered = good._replace(quantities=(0.5, *good.quantities[1:]))
    assert "invalid tag (step 40)" in gate.refusal(tampered, 45)
    assert "invalid tag" in gate.refusal(good._replace(sec=1), 45)  # the stamp is tagged
    assert "invalid tag" in gate.refusal(good._replace(tag=os.urandom(32)), 45)
    assert "invalid tag" in gate.refusal(genuine_sample(keys, machine=4), 45)  # 4's key
    late = 40 + REPLAY_WINDOW_STEPS
    assert gate.refusal(good, late) is None  # a late copy: stale, not an intrusion
    assert gate.refusal(good, late + 1) == "machine 3: refused a measurement, replay of step 40"
    assert gate.intrusions == 6 and gate.by_kind == {"run": 1, "tag": 4, "replay": 1}
    reports = gate.take_reports()  # each kind once: the first of it
    assert [r.split(", ", 1)[1].split(" (")[0] for r in reports] == [
        "another run's", "invalid tag", "replay of step 40"]
    assert gate.take_reports() == []
    gate.refusal(other, 45 + REPORT_EVERY_STEPS - 1)  # too soon for another report
    assert gate.take_reports() == []
    gate.refusal(other, 45 + REPORT_EVERY_STEPS)
    assert gate.take_reports() == [f"machine 3: refused a measurement, another run's (run id "
                                   f"{other.run_id.hex()[:8]}..) (3 of this kind so far)"]


def test_a_run_id_given_in_hex_is_checked():
    from spm_runtime.auth import parse_run_id
    keys = RunKeys.fresh()
    assert parse_run_id(keys.run_label) == keys.run_id
    for bad in ("", "00" * 16, "zz" * 16, "ab" * 15):
        with pytest.raises(ValueError, match="32 hex digits"):
            parse_run_id(bad)


def test_the_board_never_puts_an_older_steps_command_over_a_newer_one():
    from spm_runtime.lockstep import CommandBoard
    board = CommandBoard(2, "hold", 5)
    board.open_step()
    board.accept(0, 0.5, 10)  # step 10's own answer
    assert not board.accept_late(0, 0.4, 9)  # answered already
    assert board.accept_late(1, 0.3, 8) and not board.accept_late(1, 0.2, 7)  # reordered
    assert board.accept_late(1, 0.35, 9)  # newer than the late one held
    board.close_step()
    assert list(board.u_applied) == [0.5, 0.35] and list(board.u_step) == [10, 9]
    board.open_step()  # step 11: machine 1's answer to step 8 comes now, after step 9's
    assert not board.accept_late(1, 0.3, 8)
    board.close_step()
    assert list(board.u_applied) == [0.5, 0.35] and list(board.u_step) == [10, 9]
