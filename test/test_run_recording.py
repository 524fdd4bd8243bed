"""The simulator's own recording (spm_runtime.lockstep.RunRecording): messages held and
written in batches; the file read back with mcap's reader (an independent one: the writer is
Foxglove's SDK)."""

from __future__ import annotations

from mcap.reader import make_reader

from spm_runtime.lockstep import FLUSH_MESSAGES, RunRecording
from spm_sim.interface import MachineId

MACHINES = MachineId.all(2)


def read_back(path) -> list[tuple[str, int, bytes]]:
    with path.open("rb") as fh:
        messages = make_reader(fh).iter_messages(log_time_order=False)
        return [(channel.topic, message.log_time, message.data)
                for _schema, channel, message in messages]


def test_held_messages_are_written_in_order_when_the_recording_closes(tmp_path):
    path = tmp_path / "run.mcap"
    recording = RunRecording(path, {"scenario_name": "test"}, len(MACHINES))
    recording.write_measurement(0, b"\x00\x01sample-0", 10)
    recording.write_measurement(1, b"\x00\x01sample-1", 11)
    recording.write_command(1, b"\x00\x01command-1")
    recording.write("/grid/snapshot", b"\x00\x01snapshot", 12)
    assert recording.writer.messages == 0  # held until a batch is written
    recording.close()
    messages = read_back(path)
    assert [(topic, data) for topic, _t, data in messages] == [
        (MACHINES[0].measurement_topic, b"\x00\x01sample-0"),
        (MACHINES[1].measurement_topic, b"\x00\x01sample-1"),
        (MACHINES[1].command_topic, b"\x00\x01command-1"),
        ("/grid/snapshot", b"\x00\x01snapshot")]
    assert [t for _topic, t, _data in messages][:2] == [10, 11]
    assert [t for _topic, t, _data in messages][3] == 12


def test_a_batch_is_written_once_it_is_full(tmp_path):
    path = tmp_path / "run.mcap"
    recording = RunRecording(path, {"scenario_name": "test"}, len(MACHINES))
    for k in range(FLUSH_MESSAGES - 1):
        recording.write_measurement(k % 2, k.to_bytes(4, "little"), k)
    recording.flush_if_full()
    assert recording.writer.messages == 0
    recording.write_measurement(0, b"last", FLUSH_MESSAGES)
    recording.flush_if_full()
    assert recording.writer.messages == FLUSH_MESSAGES
    recording.write_measurement(1, b"after", FLUSH_MESSAGES + 1)  # the next batch: at close
    recording.close()
    times = [t for _topic, t, _data in read_back(path)]
    assert times == [*range(FLUSH_MESSAGES - 1), FLUSH_MESSAGES, FLUSH_MESSAGES + 1]
