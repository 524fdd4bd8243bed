"""Recordings of the message layout before run ids and measurement tags (layout 1) are still
read: the analysis, `bag info` and the replay. test/data/layout1_s2_composed.mcap was recorded
with that layout's code (10 steps of S2, 54 AEC controllers, composed:
python -m spm_runtime.launcher s2_fault_bus1 --composed --t-end 0.1)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from spm_msgs.msg import MachineMeasurement

from spm_analysis.bag import info
from spm_analysis.runs import read_run
from spm_runtime.dds import free_domain_id, ros_environment
from spm_runtime.replay import read_recording
from spm_sim import interface

REPO = Path(__file__).resolve().parents[1]
LAYOUT_1 = REPO / "test" / "data" / "layout1_s2_composed.mcap"
STEPS = 11  # samples 0..10


def root_definition(path: Path, type_name: str) -> str:
    """The recorded schema's own fields (before its dependencies' sections)."""
    with path.open("rb") as fh:
        schemas = make_reader(fh).get_summary().schemas.values()
    text = next(s.data.decode() for s in schemas if s.name == type_name)
    return text.split("=" * 80)[0]


def test_the_committed_recording_is_of_the_old_layout():
    """What the readers below must cope with: no tag, no run id on the snapshot."""
    assert "auth_tag" not in root_definition(LAYOUT_1, interface.MEASUREMENT_TYPE)
    assert "run_id" not in root_definition(LAYOUT_1, interface.SNAPSHOT_TYPE)


def test_the_analysis_reads_a_layout_1_recording():
    run = read_run(LAYOUT_1, commands=True, require_finished=True)
    assert run.metadata.layout == 1 and run.metadata.scenario_name == "s2_fault_bus1"
    assert len(run.t) == STEPS and run.finished
    assert sorted(run.commands) == list(range(1, 55))
    assert len(run.commands[7].u) >= STEPS


def test_bag_info_says_the_layout():
    text = info(LAYOUT_1)
    assert "message layout 1, run id not recorded" in text and "complete" in text


def test_the_replay_reads_a_layout_1_recordings_samples():
    """Read with the file's own schema into this layout's message, untagged (the replay tags
    each with its own key when it sends it)."""
    rec = read_recording(LAYOUT_1, [7]).machines[7]
    assert sorted(rec.measurements) == list(range(STEPS)) and rec.measurement_conflicts == 0
    msg = rec.measurements[3]
    assert isinstance(msg, MachineMeasurement) and (msg.machine_index, msg.step) == (7, 3)
    assert not any(msg.auth_tag) and any(msg.run_id)
    assert 0.5 < msg.v_t < 1.5


@pytest.mark.ros
@pytest.mark.slow
def test_a_layout_1_recording_replays_identically(processes, tmp_path):
    """Live controllers of this version, sent the old file's samples in this layout (tagged
    with the replay's key for the recorded run id), give the recorded commands exactly."""
    env = ros_environment(free_domain_id(), many_participants=True)
    env["PYTHONUNBUFFERED"] = "1"
    proc = processes.start([sys.executable, "-m", "spm_runtime.replay", str(LAYOUT_1),
                            "--machine", "1", "7", "--log-dir", str(tmp_path / "logs")],
                           env=env, cwd=REPO)
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stdout + stderr[-3000:]
    rows = [line.split() for line in stdout.splitlines() if line.split()[:1] in (["1"], ["7"])]
    assert len(rows) == 2 and all(r[-1] == "identical" for r in rows), stdout
