"""MCAP runs -> Trajectory -> indices, Table II, figures, CLI (synthetic runs written in
tmp_path)."""

import io
import json
import math
import struct
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import unavailable
from mcap_fixtures import snapshot_message, trajectory_from_arrays, write_run
from rosbags.highlevel import AnyReader

from spm_analysis import analyze as cli
from spm_analysis.mcap_reader import DECODERS, RunFileError
from spm_analysis.paper import PAPER_TABLE_II, paper_scenario
from spm_analysis.report import evaluate_files, markdown_report
from spm_analysis.runs import RunMismatchError, check_same_scenario, read_run
from spm_analysis.summary import analyze_run, write_outputs
from spm_analysis.table_ii import (
    ComparisonCell,
    best_by_index,
    compare_scenario,
    paper_notation,
)
from spm_runtime.mcap_format import ros2msg_schema
from spm_sim.interface import SNAPSHOT_TYPE
from spm_sim.trajectory import CommandSeries, EventRecord, RunMetadata
from spm_sim.units import OMEGA_S

DT = 0.01
N = 801  # 0 .. 8 s
T = np.round(np.arange(N) * DT, 10)
M, B = 3, 5
T_FAULT, T_CLEAR = 0.2, 0.45
F_SPEED, SIGMA = 1.25, 0.5  # Hz, 1/s
V_OFFSETS = np.array([0.01, -0.02, 0.0, 0.03, -0.04])  # settled bus-voltage changes, pu
EVENTS = [
    EventRecord(T_FAULT, "bus_fault", 1, 0, 0, 1e-4, "fault at bus 1"),
    EventRecord(T_CLEAR, "fault_clear", 1, 0, 0, math.nan, "fault at bus 1 cleared"),
]


def scenario_yaml(name: str, controller: str) -> str:
    return yaml.safe_dump({"name": name, "t_end": 8.0, "controllers": {"default": controller},
                           "events": [{"t": T_FAULT, "kind": "bus_fault", "bus": 1}]})


def metadata(name: str, controller: str) -> dict[str, str]:
    return {"scenario_name": name, "scenario_yaml": scenario_yaml(name, controller),
            "controller_kind": controller, "parameters_yaml": "c1: 1.0\n",
            "software_version": "0.1.0-test"}


def synthetic_arrays(scale: float = 1.0) -> dict[str, np.ndarray]:
    """Known responses: S_ω_j decaying sines after clearing (amplitudes 1, 2, 3 × 1e-3 ×
    scale), bus voltages step by V_OFFSETS × scale at the fault, Q_e constant, E_fd a ramp."""
    tau = np.clip(T - T_CLEAR, 0, None)
    wave = np.where(T >= T_CLEAR, np.exp(-SIGMA * tau) * np.sin(2 * np.pi * F_SPEED * tau), 0)
    amps = scale * 1e-3 * np.array([1.0, 2.0, 3.0])
    v = 1.0 + np.where(T[:, None] >= T_FAULT, scale * V_OFFSETS[None, :], 0.0)
    return {
        "t": T,
        "step": np.arange(N),
        "bus_numbers": np.arange(1, B + 1),
        "machine_buses": np.array([1, 3, 5]),
        "bus_v": v,
        "bus_theta": np.zeros((N, B)),
        "omega": OMEGA_S * wave[:, None] * amps[None, :],
        "delta": np.zeros((N, M)),
        "p_e": np.ones((N, M)),
        "q_e": np.full((N, M), 0.3),
        "e_q_prime": np.ones((N, M)),
        "e_d_prime": np.zeros((N, M)),
        "e_fd": 2.0 + scale * 0.01 * np.clip(T - T_FAULT, 0, None)[:, None] * np.ones((1, M)),
        "u": np.zeros((N, M)),
        "active_event": np.where((T >= T_FAULT) & (T < T_CLEAR), "fault at bus 1", ""),
    }


def write(path: Path, controller: str = "aec", scale: float = 1.0, name: str = "s2_fault_bus1",
          **kwargs) -> Path:
    kwargs.setdefault("metadata", metadata(name, controller))
    return write_run(path, synthetic_arrays(scale), EVENTS, **kwargs)


@pytest.fixture(scope="module")
def aec_file(tmp_path_factory) -> Path:
    return write(tmp_path_factory.mktemp("runs") / "aec.mcap")


def test_read_run_round_trip(aec_file):
    run = read_run(aec_file)
    ref = synthetic_arrays()
    assert run.complete and run.warnings == []
    assert run.metadata.present and run.scenario_name == "s2_fault_bus1"
    assert run.controller_kind == "aec" and run.metadata.software_version == "0.1.0-test"
    assert run.bus_v.shape == (N, B) and run.omega.shape == (N, M)
    np.testing.assert_array_equal(run.t, T)
    np.testing.assert_array_equal(run.omega, ref["omega"])
    np.testing.assert_array_equal(run.bus_numbers, ref["bus_numbers"])
    assert run.active_event[30] == "fault at bus 1" and run.active_event[0] == ""
    assert [e.kind for e in run.events] == ["bus_fault", "fault_clear"]
    assert run.event_times() == (T_FAULT, T_CLEAR)
    assert run.final_state == "done"


@pytest.mark.parametrize("decoder", ["mcap_ros2", "rosbags"])
def test_decoders_agree(aec_file, decoder):
    a, b = read_run(aec_file), read_run(aec_file, decoder=decoder)
    for name in ("t", "step", "bus_numbers", "machine_buses", "bus_v", "bus_theta", "delta",
                 "omega", "p_e", "q_e", "e_q_prime", "e_d_prime", "e_fd", "u"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.active_event == b.active_event
    assert [repr(e) for e in a.events] == [repr(e) for e in b.events]  # value NaN != NaN


def test_rosbags_anyreader_opens_our_files(aec_file):
    with AnyReader([aec_file]) as reader:
        conns = [c for c in reader.connections if c.topic == "/grid/snapshot"]
        assert conns[0].msgtype == "spm_msgs/msg/SystemSnapshot"
        msgs = [reader.deserialize(raw, c.msgtype)
                for c, _, raw in reader.messages(connections=conns)]
    assert len(msgs) == N
    np.testing.assert_array_equal(msgs[100].bus_v, synthetic_arrays()["bus_v"][100])


def test_indices_of_a_synthetic_run(aec_file):
    s = analyze_run(read_run(aec_file))
    amps = 1e-3 * np.array([1.0, 2.0, 3.0])
    w = 2 * np.pi * F_SPEED
    tau_peak = math.atan(w / SIGMA) / w
    peak = math.exp(-SIGMA * tau_peak) * math.sin(w * tau_peak)
    speed = s.indices["s_omega"]
    assert speed.os == pytest.approx(amps.mean() * peak, rel=3e-3)
    assert speed.os_max_channel == pytest.approx(amps.max() * peak, rel=3e-3)
    assert speed.of == pytest.approx(F_SPEED, rel=0.01)
    volt = s.indices["v_t"]
    assert volt.os == pytest.approx(np.abs(V_OFFSETS).mean())
    assert volt.sse == pytest.approx(np.abs(V_OFFSETS).mean())
    assert volt.of == 0.0 and volt.os_max_channel == pytest.approx(0.04)
    assert s.indices["q_e"].to_dict()["os"] == 0.0 and s.indices["q_e"].sse == 0.0
    # E_fd ramps by 0.01/s from 0.2 s: mean over the last second (7-8 s) = 0.01 * (7.5 - 0.2)
    assert s.indices["e_fd"].sse == pytest.approx(0.01 * (7.5 - T_FAULT), rel=1e-9)
    assert s.stable and s.paper_scenario == "S2"


def test_metadata_missing_is_tolerated(tmp_path):
    run = read_run(write(tmp_path / "x.mcap", metadata=None))
    assert not run.metadata.present and run.scenario_name == "x"
    assert any("metadata" in w for w in run.warnings)


def test_not_mcap_and_missing_file(tmp_path):
    bad = tmp_path / "notes.mcap"
    bad.write_text("hello, not a bag\n")
    with pytest.raises(RunFileError, match=r"notes\.mcap: not an MCAP file"):
        read_run(bad)
    with pytest.raises(RunFileError, match="no such file"):
        read_run(tmp_path / "absent.mcap")


def test_truncated_file_keeps_complete_chunks(tmp_path, aec_file):
    full = write(tmp_path / "chunked.mcap", chunk_size=16 * 1024)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: int(full.stat().st_size * 0.6)])
    run = read_run(cut)
    assert not run.complete and any("truncated" in w for w in run.warnings)
    assert 50 < len(run.t) < N
    np.testing.assert_array_equal(run.omega, synthetic_arrays()["omega"][: len(run.t)])
    with pytest.raises(RunFileError, match="incomplete recording"):
        read_run(cut, allow_incomplete=False)


def middle_chunk_byte(data: bytes) -> int:
    """The offset of a byte in the middle of the chunk record nearest the file's middle (a
    byte elsewhere, a message index, is not read by a streaming reader)."""
    chunk_opcode, offset, best = 0x06, 8, None  # after the magic; MCAP records: op, u64, body
    while offset < len(data) - 8:
        length = struct.unpack_from("<Q", data, offset + 1)[0]
        middle = offset + 9 + length // 2
        if data[offset] == chunk_opcode and (best is None or abs(middle - len(data) // 2)
                                             < abs(best - len(data) // 2)):
            best = middle
        offset += 9 + length
    assert best is not None
    return best


def test_corrupt_chunk_is_detected(tmp_path):
    full = write(tmp_path / "c.mcap", chunk_size=16 * 1024, metadata=None)
    data = bytearray(full.read_bytes())
    data[middle_chunk_byte(data)] ^= 0xFF
    full.write_bytes(bytes(data))
    run = read_run(full)
    assert not run.complete and len(run.t) < N


def test_run_without_snapshots_is_refused(tmp_path):
    path = write_run(tmp_path / "events_only.mcap",
                     {"t": T[:0], "bus_numbers": [], "machine_buses": []}, EVENTS,
                     final_state=None)
    with pytest.raises(RunFileError, match=r"no /grid/snapshot messages.*\/grid\/events"):
        read_run(path)


def test_commands_are_read_when_asked(tmp_path):
    steps = np.arange(N)
    cmds = {j: CommandSeries(j, T, steps, np.full(N, 0.1 * j), np.zeros(N, dtype=int), "rnc")
            for j in (1, 2, 3)}
    path = write(tmp_path / "cmd.mcap", controller="rnc", commands=cmds, metadata=None)
    run = read_run(path, commands=True)
    assert sorted(run.commands) == [1, 2, 3]
    np.testing.assert_allclose(run.commands[2].u, 0.2)
    assert run.controller_kind == "rnc"  # from the commands, metadata absent
    assert read_run(path).commands == {}


def test_scenario_mismatch_is_refused(tmp_path):
    a = read_run(write(tmp_path / "a.mcap", "aec"))
    b = read_run(write(tmp_path / "b.mcap", "rnc"))
    check_same_scenario([a, b])  # only the controllers differ
    c = read_run(write(tmp_path / "c.mcap", "none", name="s3_multiple_faults"))
    with pytest.raises(RunMismatchError, match="not runs of one scenario"):
        check_same_scenario([a, c])


def three_controllers(tmp_path: Path) -> list[Path]:
    # scales: aec smallest response, none largest -> aec best everywhere but Q_e (all 0)
    return [write(tmp_path / f"{k}.mcap", k, scale)
            for k, scale in (("aec", 0.5), ("rnc", 1.0), ("none", 2.0))]


def test_best_controller_and_table_ii(tmp_path):
    summaries = [analyze_run(read_run(p)) for p in three_controllers(tmp_path)]
    best = best_by_index(summaries)
    assert best[("os", "s_omega")] == ["aec"]
    assert best[("sse", "v_t")] == ["aec"]
    assert best[("os", "q_e")] == ["aec", "rnc", "none"]  # all zero: a tie
    assert best[("of", "s_omega")] == ["aec", "rnc", "none"]  # same frequency in all runs
    cells = compare_scenario(summaries)
    cell = next(c for c in cells if c.index == "os" and c.output == "v_t")
    assert (cell.ours, cell.paper, cell.agrees) == ("AEC", "AEC", True)
    assert paper_notation(["aec", "rnc"]) == "*"
    text = markdown_report(summaries)
    assert "s2_fault_bus1 (paper S2)" in text and "AEC / AEC ✓" in text


def test_unstable_run_ranks_last(tmp_path):
    arrays = synthetic_arrays(0.1)
    arrays["omega"] = arrays["omega"].copy()
    arrays["omega"][600:] = np.nan  # blew up at t = 6 s
    paths = [write_run(tmp_path / "none.mcap", arrays, EVENTS, metadata("s2_x", "none"),
                       final_state=3),
             write(tmp_path / "aec.mcap", "aec", 1.0, name="s2_x")]
    summaries = [analyze_run(read_run(p)) for p in paths]
    assert not summaries[0].stable and summaries[1].stable
    assert best_by_index(summaries)[("os", "s_omega")] == ["aec"]


def test_paper_table_is_complete():
    assert len(PAPER_TABLE_II) == 9
    assert PAPER_TABLE_II[("os", "S3")]["s_omega"] == "RNC"
    assert PAPER_TABLE_II[("of", "S1")] == {"s_omega": "RNC", "v_t": "*", "q_e": "*", "e_fd": "*"}
    assert paper_scenario("s1_line_outage") == "S1" and paper_scenario("s12") is None


def test_cli_analyze_compare_report(tmp_path):
    paths = [str(p) for p in three_controllers(tmp_path)]
    out = io.StringIO()
    assert cli.main(["analyze", paths[0], "--out", str(tmp_path / "a")], stream=out) == 0
    assert "S_ω" in out.getvalue() and "s2_fault_bus1" in out.getvalue()
    doc = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert doc["runs"][0]["indices"]["v_t"]["sse"] == pytest.approx(
        0.5 * np.abs(V_OFFSETS).mean())
    assert (tmp_path / "a" / "summary.csv").read_text().count("\n") == 1 + 4
    assert len(list((tmp_path / "a" / "figures").glob("*.png"))) == 4

    out = io.StringIO()
    assert cli.main(["compare", *paths, "--out", str(tmp_path / "c")], stream=out) == 0
    assert "AEC / AEC" in out.getvalue()
    figs = sorted(p.name for p in (tmp_path / "c" / "figures").glob("*.png"))
    assert figs == sorted(f"s2_fault_bus1_{o}.png" for o in
                          ("s_omega", "v_t", "q_e", "e_fd", "mean_errors"))
    report = (tmp_path / "c" / "report.md").read_text()
    assert "](figures/s2_fault_bus1_v_t.png)" in report

    other = write(tmp_path / "other.mcap", "rnc", name="s1_line_outage")
    err = io.StringIO()
    assert cli.main(["compare", paths[0], str(other), "--out", str(tmp_path / "x")],
                    stream=err) == 2
    assert cli.main(["report", *paths, str(other), "--out", str(tmp_path / "r"),
                     "--no-figures"], stream=io.StringIO()) == 0
    assert "## s1_line_outage (paper S1)" in (tmp_path / "r" / "report.md").read_text()


def test_empty_embedded_schema_falls_back_to_local_definition(tmp_path):
    # rosbag2 writes an empty definition when it cannot find a type's .msg file
    from mcap.writer import Writer
    from mcap_ros2._dynamic import serialize_dynamic


    encode = serialize_dynamic(SNAPSHOT_TYPE, ros2msg_schema(SNAPSHOT_TYPE))[SNAPSHOT_TYPE]
    arrays = synthetic_arrays()
    path = tmp_path / "bare.mcap"
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start(profile="ros2", library="test")
        schema_id = writer.register_schema(SNAPSHOT_TYPE, "ros2msg", b"")
        channel_id = writer.register_channel("/grid/snapshot", "cdr", schema_id)
        for k in range(20):
            writer.add_message(channel_id, k, encode(snapshot_message(arrays, k)), k)
        writer.finish()
    run = read_run(path)
    np.testing.assert_array_equal(run.bus_v, arrays["bus_v"][:20])


RCLPY_SNIPPET = """
import sys
from rclpy.serialization import serialize_message
from spm_msgs.msg import SystemSnapshot
for k in range(3):
    m = SystemSnapshot()
    m.header.stamp.sec, m.header.stamp.nanosec = 0, 10_000_000 * k
    m.step = k
    m.bus_numbers = [1, 2]
    m.bus_v, m.bus_theta = [1.0 + k, 0.5], [0.0, 0.1]
    m.machine_buses = [2]
    for name in ("delta", "omega", "p_e", "q_e", "e_q_prime", "e_d_prime", "e_fd", "u"):
        setattr(m, name, [0.25 * k])
    m.active_event = "fault" if k else ""
    sys.stdout.write(serialize_message(m).hex() + "\\n")
m = SystemSnapshot()  # mostly empty arrays: serialize_message leaves unused bytes at the end
m.step, m.bus_v = 7, [1.0, 2.0]
sys.stdout.write(serialize_message(m).hex() + "\\n")
"""


def test_rclpy_serialized_bytes_decode(tmp_path):
    """Bytes as the recorder gets them from rclpy (trailing unused bytes included)."""
    import subprocess
    import sys

    from mcap.writer import Writer


    proc = subprocess.run([sys.executable, "-c", RCLPY_SNIPPET], capture_output=True,
                          text=True, timeout=120)
    if proc.returncode != 0:
        unavailable(f"rclpy / spm_msgs not available: {proc.stderr.strip()[-200:]}")
    *payloads, sparse = [bytes.fromhex(line) for line in proc.stdout.split()]

    for make in DECODERS.values():
        decoder = make()
        decoder.add_schema(SNAPSHOT_TYPE, "ros2msg", ros2msg_schema(SNAPSHOT_TYPE).encode())
        msg = decoder.decode(SNAPSHOT_TYPE, sparse)
        assert msg.step == 7 and list(msg.bus_v) == [1.0, 2.0] and msg.active_event == ""
    path = tmp_path / "rclpy.mcap"
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start(profile="ros2", library="test")
        sid = writer.register_schema(SNAPSHOT_TYPE, "ros2msg",
                                     ros2msg_schema(SNAPSHOT_TYPE).encode())
        cid = writer.register_channel("/grid/snapshot", "cdr", sid)
        for k, payload in enumerate(payloads):
            writer.add_message(cid, k, payload, k)
        writer.finish()
    for decoder in ("numpy", "mcap_ros2", "rosbags"):
        run = read_run(path, decoder=decoder)
        np.testing.assert_array_equal(run.bus_v[:, 0], [1.0, 2.0, 3.0])
        np.testing.assert_array_equal(run.e_fd[:, 0], [0.0, 0.25, 0.5])
        np.testing.assert_array_equal(run.t, [0.0, 0.01, 0.02])
        assert run.active_event == ["", "fault", "fault"]


def test_run_nan_from_the_start_gives_null_in_strict_json(tmp_path):

    arrays = synthetic_arrays()
    arrays["omega"] = np.full_like(arrays["omega"], np.nan)
    run = read_run(write_run(tmp_path / "nan.mcap", arrays, EVENTS, metadata("s1_x", "none"),
                             final_state=3))
    assert run.final_state == "diverged" and any("non-finite" in w for w in run.warnings)
    summary = analyze_run(run)
    assert not summary.stable and math.isnan(summary.indices["v_t"].os)
    json_path, _ = write_outputs([summary], tmp_path / "out")
    doc = json.loads(json_path.read_text(), parse_constant=lambda c: pytest.fail(c))
    assert doc["runs"][0]["indices"]["s_omega"]["os"] is None


def test_cli_analyze_keeps_figures_of_repeated_runs(tmp_path):
    a = write(tmp_path / "r1.mcap")
    b = write(tmp_path / "r2.mcap")
    assert cli.main(["analyze", str(a), str(b), "--out", str(tmp_path / "o")],
                    stream=io.StringIO()) == 0
    names = sorted(p.name for p in (tmp_path / "o" / "figures").glob("*.png"))
    assert len(names) == 8 and "s2_fault_bus1_aec_2_v_t.png" in names


def test_in_memory_run_matches_the_recorded_one(aec_file):

    memory = trajectory_from_arrays(synthetic_arrays(), EVENTS,
                             RunMetadata(scenario_name="s2_fault_bus1", controller_kind="aec"))
    a, b = analyze_run(memory), analyze_run(read_run(aec_file))
    for output in a.indices:
        assert a.indices[output].to_dict() == b.indices[output].to_dict()


def test_cli_defaults_to_analyze(aec_file, tmp_path):
    out = io.StringIO()
    assert cli.main([str(aec_file), "--out", str(tmp_path), "--no-figures"], stream=out) == 0
    assert "s2_fault_bus1" in out.getvalue() and (tmp_path / "summary.csv").is_file()


def test_late_start_and_gaps_are_reported(tmp_path):
    arrays = {k: (v[50:] if isinstance(v, np.ndarray) and len(v) == N else v)
              for k, v in synthetic_arrays().items()}
    keep = np.ones(N - 50, dtype=bool)
    keep[100:110] = False  # ten dropped snapshots
    arrays = {k: (v[keep] if isinstance(v, np.ndarray) and len(v) == N - 50 else v)
              for k, v in arrays.items()}
    run = read_run(write_run(tmp_path / "late.mcap", arrays, EVENTS, metadata("s2_x", "aec")))
    text = " | ".join(run.warnings)
    assert "starts at step 50" in text and "precedes the first snapshot" in text
    assert "10 snapshot steps missing" in text


def test_partial_agreement_and_evaluate_files(tmp_path):

    assert ComparisonCell("os", "s_omega", "AEC", "*", {}).partly_agrees
    assert not ComparisonCell("os", "v_t", "IEEE", "*", {}).partly_agrees
    assert not ComparisonCell("os", "v_t", "AEC", "AEC", {}).partly_agrees
    summaries, report = evaluate_files(three_controllers(tmp_path), tmp_path / "ev",
                                       figures=False)
    assert [s.controller for s in summaries] == ["aec", "rnc", "none"]
    text = report.read_text()
    assert "cells name the same best controller" in text
    assert "| OS | AEC / * ~ (×2.0 vs RNC) |" in text
