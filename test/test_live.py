"""A run served live (`spm_aec run --live`, spm_runtime.live): a real run, a client speaking
Foxglove's WebSocket protocol (test/foxglove_client.py, on the websockets package, not the
SDK), messages decoded with mcap_ros2 from the schema the server advertised and compared
with the recording read by rosbags; the bounded queue between the run and the server."""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from foxglove_client import FoxgloveClient
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_fixtures import read_topic
from mcap_ros2.decoder import DecoderFactory

from aec_node.closed_loop import run_closed_loop
from spm_analysis.foxglove_layout import SCRIPT_TOPIC, layout_json
from spm_runtime.live import BoundedBatches, LiveAddress, LiveFeed, address_problem
from spm_runtime.mcap_format import McapRunWriter
from spm_sim import interface
from spm_sim.interface import MachineId
from spm_sim.paths import config_dir
from spm_sim.scenario import load_scenario

SCENARIO = "s2_fault_bus1"
PARAMS = config_dir() / "controllers.yaml"
MACHINE = MachineId(7)
N_MACHINES = 54


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]




def connect(url: str, proc: subprocess.Popen, timeout_s: float = 120.0,
            keepalive: bool = True) -> FoxgloveClient:
    """The client, once the run's server listens (the simulator starts it before its
    handshake)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return FoxgloveClient(url, keepalive=keepalive).open()
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def decoder(client: FoxgloveClient, topic: str):
    """mcap_ros2's decoder for the schema the server advertised on the topic."""
    channel = client.channels[topic]
    assert (channel.encoding, channel.schema_encoding) == ("cdr", "ros2msg")
    schema = Schema(id=1, name=channel.schema_name, encoding=channel.schema_encoding,
                    data=channel.schema.encode())
    return DecoderFactory().decoder_for("cdr", schema)


T_END = 6.0
TOPICS = [interface.SNAPSHOT, MACHINE.command_topic]


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """A short run with --live, a client subscribed to the snapshot and machine 7's command
    during the start-up, taking a part of the run and leaving while it runs: the recording,
    what the client decoded, the launcher's output."""
    port = free_port()
    out = tmp_path_factory.mktemp("live") / "live.mcap"
    run = subprocess.Popen(
        [sys.executable, "-m", "spm_runtime.launcher", SCENARIO, "--composed", "--t-end",
         str(T_END), "--output", str(out), "--live", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    got: dict[str, list] = {topic: [] for topic in TOPICS}
    try:
        client = connect(LiveAddress("127.0.0.1", port).url, run)
        client.wait_for_channels(TOPICS)
        decode = {topic: decoder(client, topic) for topic in TOPICS}
        client.subscribe(TOPICS)
        while min(len(v) for v in got.values()) < 150:
            received = client.receive()
            assert received is not None, "the server sent nothing for 30 s"
            got[received.topic].append(decode[received.topic](received.data))
        client.close()  # mid-run: the run goes on without it
        stdout, stderr = run.communicate(timeout=600)
    finally:
        if run.poll() is None:
            run.kill()
            run.communicate()
    assert run.returncode == 0, stdout + stderr[-3000:]
    return out, got, stdout


def test_a_client_gets_the_recordings_values_and_leaving_mid_run_disturbs_nothing(live_run):
    """What the client decoded equals the recording's messages of the same steps; the run
    completes every step as the in-process closed loop gives it (1e-9), none missed."""
    out, got, stdout = live_run
    assert "outcome: completed" in stdout
    snapshots = read_topic(out, interface.SNAPSHOT)
    final_step = snapshots[-1].step
    assert got[interface.SNAPSHOT][-1].step < final_step  # it did leave before the end
    by_step = {s.step: s for s in snapshots}
    for live in got[interface.SNAPSHOT]:
        recorded = by_step[live.step]
        for name in ("delta", "omega", "bus_v", "e_fd", "u", "e_q_prime"):
            np.testing.assert_array_equal(np.array(getattr(live, name)),
                                          np.array(getattr(recorded, name)), err_msg=name)
        assert live.header.stamp.sec == recorded.header.stamp.sec
        assert live.header.stamp.nanosec == recorded.header.stamp.nanosec
    commands = {c.step: c for c in read_topic(out, MACHINE.command_topic)}
    for live in got[MACHINE.command_topic]:
        assert live.machine_index == int(MACHINE)
        assert (live.u, live.status) == (commands[live.step].u, commands[live.step].status)
    assert got[interface.SNAPSHOT][0].step == 0  # subscribed before the run stepped
    # not disturbed: every step, none missed, the closed loop's numbers
    assert [s.step for s in snapshots] == list(range(final_step + 1))
    assert read_topic(out, interface.STATUS)[-1].missed_deadlines == 0
    reference = run_closed_loop(load_scenario(SCENARIO).with_horizon(T_END), PARAMS,
                                kinds=["aec"] * N_MACHINES)
    for name in ("u", "omega", "bus_v"):
        np.testing.assert_allclose(np.array([getattr(s, name) for s in snapshots]),
                                   getattr(reference, name), rtol=0, atol=1e-9, err_msg=name)


def test_replay_live_plays_the_recording_back_as_recorded(live_run, tmp_path):
    """`spm_aec replay RUN --live --once`: a client gets every snapshot and status of the
    recording, its bytes and log times, in order, under the file's schema; then it ends."""
    out = live_run[0]
    port = free_port()
    topics = [interface.SNAPSHOT, interface.STATUS]
    player = subprocess.Popen(
        [sys.executable, "-m", "spm_runtime.replay", str(out), "--live", str(port), "--once",
         "--speed", "4"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)
    try:
        client = connect(LiveAddress("127.0.0.1", port).url, player)
        client.wait_for_channels(topics)
        assert "playbackControl" in client.server_info["capabilities"]  # the app's scrubber
        client.subscribe(topics)
        got = []
        while (received := client.receive(10)) is not None:
            got.append((received.topic, received.log_time_ns, received.data))
        client.close()
        _, stderr = player.communicate(timeout=120)
    finally:
        if player.poll() is None:
            player.kill()
            player.communicate()
    assert player.returncode == 0, stderr[-3000:]
    with out.open("rb") as fh:
        reader = make_reader(fh)
        recorded = [(c.topic, m.log_time, m.data) for s, c, m in reader.iter_messages(
            topics=topics, log_time_order=True)]
        schemas = {c.topic: s for s, c, _ in reader.iter_messages(topics=topics)}
        every = [m.log_time for _, _, m in reader.iter_messages()]
    assert got == recorded
    first, last = min(every), max(every)
    start, end = client.server_info["dataStartTime"], client.server_info["dataEndTime"]
    assert (start["sec"] * 10**9 + start["nsec"], end["sec"] * 10**9 + end["nsec"]) == (
        first, last)  # the file's own range: the timeline of the recording opened as a file
    for topic in topics:
        assert client.channels[topic].schema.encode() == schemas[topic].data


def test_a_client_that_reads_nothing_does_not_hold_the_run(tmp_path):
    """A client subscribed to every topic that never reads (its socket and the server's
    outbox fill): the run completes, its recording complete, every step in it, and the
    server is stopped at the end although the client cannot take its close frame."""
    port = free_port()
    out = tmp_path / "slow.mcap"
    run = subprocess.Popen(
        [sys.executable, "-m", "spm_runtime.launcher", SCENARIO, "--composed", "--t-end", "3",
         "--output", str(out), "--live", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        client = connect(LiveAddress("127.0.0.1", port).url, run, keepalive=False)
        client.wait_for_channels([interface.SNAPSHOT, interface.STATUS])
        client.subscribe(sorted(client.channels))  # and then reads nothing
        stdout, stderr = run.communicate(timeout=600)
    finally:
        if run.poll() is None:
            run.kill()
            run.communicate()
    assert run.returncode == 0, stdout + stderr[-3000:]
    assert "outcome: completed" in stdout
    snapshots = read_topic(out, interface.SNAPSHOT)
    assert [s.step for s in snapshots] == list(range(301))
    log = (out.with_suffix(".logs") / "simulator.log").read_text()
    assert re.search(r"live at ws://127.0.0.1:\d+: 1 client\(s\), \d+ messages forwarded, "
                     r"\d+ dropped", log), log[-2000:]
    client.close()


def test_a_full_queue_drops_its_oldest_batches_and_counts_them():
    """The run's side of a slow client: put never waits; past the bound the oldest batches
    go, counted; the newest always stays."""
    queue = BoundedBatches(bound=10)
    for k in range(6):  # 6 batches of 4 messages
        queue.put(([1] * 4, [bytes([k])] * 4, [k] * 4))
    assert (queue.offered, queue.dropped, queue.queued) == (24, 16, 8)
    assert [queue.take()[2][0], queue.take()[2][0], queue.take()] == [4, 5, None]
    queue.put(([1] * 12, [b"x"] * 12, [9] * 12))  # larger than the bound alone: kept
    assert (queue.queued, queue.dropped) == (12, 16)


def test_the_feed_forwards_the_writers_batches_to_a_subscribed_client(tmp_path):
    """Nothing is offered before a client subscribes; then every batch the writer writes
    reaches it, bytes and log times as written (and the file has them too)."""
    feed = LiveFeed(LiveAddress("127.0.0.1", free_port()))
    writer = McapRunWriter(tmp_path / "w.mcap", {"scenario_name": "test"}, feed)
    channel = writer.add_channel(interface.SNAPSHOT, interface.SNAPSHOT_TYPE)
    writer.write_all([channel], [b"before"], [1])
    assert feed.offered == 0  # nobody subscribed: not even queued
    client = FoxgloveClient(feed.address.url).open()
    client.wait_for_channels([interface.SNAPSHOT])
    client.subscribe([interface.SNAPSHOT])
    deadline = time.monotonic() + 30
    while not feed.active and time.monotonic() < deadline:
        time.sleep(0.01)
    writer.write_all([channel, channel], [b"one", b"two"], [2, 3])
    writer.write(channel, b"three", 4)
    got = [client.receive(10) for _ in range(3)]
    assert [(r.data, r.log_time_ns) for r in got] == [(b"one", 2), (b"two", 3), (b"three", 4)]
    client.close()
    writer.close()
    assert (feed.offered, feed.forwarded, feed.dropped, feed.clients) == (3, 3, 0, 1)


def test_a_port_in_use_is_said_before_the_run_starts():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        problem = address_problem(LiveAddress("127.0.0.1", taken.getsockname()[1]))
    assert problem is not None and "cannot listen" in problem
    assert address_problem(LiveAddress("127.0.0.1", 0)) is not None


@pytest.mark.parametrize("args, says", [
    (["--live", "--no-record"], "--live serves the recording's messages"),
    (["--live-host", "0.0.0.0"], "--live-host is the address of --live"),
    (["--live", "70000"], "port must be in 1..65535"),
])
def test_live_options_are_checked(tmp_path, args, says):
    done = subprocess.run([sys.executable, "-m", "spm_runtime.launcher", SCENARIO, *args],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert says in done.stderr


def test_the_shipped_layout_is_the_one_the_code_makes():
    """config/foxglove/layout.json is `python -m spm_analysis.foxglove_layout`'s output, and
    every series it plots is a field of a served topic or of its own script's output, one
    per machine."""
    shipped = (config_dir() / "foxglove" / "layout.json").read_text()
    assert shipped == layout_json(), "stale: python -m spm_analysis.foxglove_layout > " \
                                     "config/foxglove/layout.json"
    document = json.loads(shipped)
    script = document["userScripts"]["spm_view"]["sourceCode"]
    assert f'output = "{SCRIPT_TOPIC}"' in script and f'"{interface.SNAPSHOT}"' in script
    paths = re.findall(r'"value": "([^"]+)"', shipped)
    fields = {path.rsplit("[", 1)[0] for path in paths}
    assert fields == {f"{SCRIPT_TOPIC}.omega_coi", f"{SCRIPT_TOPIC}.v_t",
                      f"{interface.SNAPSHOT}.e_fd", f"{interface.SNAPSHOT}.u"}
    for field in fields:
        indices = sorted(int(p.rsplit("[", 1)[1][:-1]) for p in paths if p.startswith(field + "["))
        assert indices == list(range(N_MACHINES)), field
    assert f'"topicPath": "{interface.EVENTS}"' in shipped.replace('": "', '": "')


def test_the_layouts_picture_is_drawn_from_a_recording(live_run, tmp_path):
    """`python -m spm_analysis.foxglove_layout --picture RUN --out FILE` (docs/live-view.md)."""
    done = subprocess.run([sys.executable, "-m", "spm_analysis.foxglove_layout", "--picture",
                           str(live_run[0]), "--out", str(tmp_path / "view.png")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert (tmp_path / "view.png").stat().st_size > 10_000
    assert (tmp_path / "view.svg").is_file()
    missing = subprocess.run([sys.executable, "-m", "spm_analysis.foxglove_layout", "--picture",
                              str(tmp_path / "none.mcap")], capture_output=True, text=True,
                             timeout=300)
    assert missing.returncode == 2 and "no such file" in missing.stderr
