"""The distributed system for real: 1 simulator + 54 controller processes + recorder on
loopback, through the project's launcher, each test on its own random ROS domain."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_fixtures import read_topic
from rosbags.highlevel import AnyReader

from aec_node.closed_loop import run_closed_loop
from spm_analysis.runs import read_run
from spm_runtime.auth import RunKeys, write_key_file
from spm_runtime.dds import free_domain_id, observer_environment, processes_in_domain
from spm_runtime.exit_codes import EXIT_REALTIME_LOST
from spm_runtime.step_trace import read_trace
from spm_sim import interface
from spm_sim.interface import MachineId
from spm_sim.paths import config_dir
from spm_sim.scenario import load_scenario

pytestmark = [pytest.mark.ros, pytest.mark.slow]

HERE = Path(__file__).resolve().parent
SCENARIO = "s2_fault_bus1"
T_END = 0.6  # fault at 0.2 s, cleared at 0.45 s
N_MACHINES = 54
PARAMS = config_dir() / "controllers.yaml"
MCAP_MAGIC = b"\x89MCAP0\r\n"


def launcher(*args: str) -> list[str]:
    return [sys.executable, "-m", "spm_runtime.launcher", *args]


def fastdds_shm_files() -> set[str]:
    return {p.name for p in Path("/dev/shm").glob("fast*")}




@pytest.fixture(scope="module")
def completed_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "s2_aec.mcap"
    domain = free_domain_id()
    shm_before = fastdds_shm_files()
    result = subprocess.run(
        launcher(SCENARIO, "--controller", "aec", "--t-end", str(T_END), "--output", str(out),
                 "--domain-id", str(domain)),
        capture_output=True, text=True, timeout=900)
    return {"result": result, "mcap": out, "domain": domain, "shm_before": shm_before}


def test_the_54_node_system_completes_the_scenario(completed_run):
    result = completed_run["result"]
    assert result.returncode == 0, result.stdout + result.stderr[-4000:]
    assert "outcome: completed" in result.stdout
    assert f"steps {round(T_END / 0.01)}," in result.stdout
    assert "missed deadlines 0," in result.stdout


def test_nothing_is_left_running_or_in_shared_memory(completed_run):
    assert processes_in_domain(completed_run["domain"]) == []
    assert fastdds_shm_files() <= completed_run["shm_before"]


def test_the_recording_is_a_ros2_mcap_an_independent_reader_opens(completed_run):
    path = completed_run["mcap"]
    with path.open("rb") as fh:
        reader = make_reader(fh)
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == "ros2"
    assert summary is not None and summary.statistics.message_count > 0
    assert all(s.encoding == "ros2msg" for s in summary.schemas.values())
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert metadata["spm_aec"]["scenario_name"] == SCENARIO
    assert metadata["spm_aec"]["controller_kind"] == "aec"
    with AnyReader([path]) as bag:
        recorded = {c.topic for c in bag.connections}
    for j in (1, 27, N_MACHINES):
        assert MachineId(j).measurement_topic in recorded
        assert MachineId(j).command_topic in recorded
    snapshots = read_topic(path, interface.SNAPSHOT)
    assert [s.step for s in snapshots] == list(range(round(T_END / 0.01) + 1))
    assert len(snapshots[0].bus_v) == 118 and len(snapshots[0].omega) == N_MACHINES
    # every status of the run is in the file (the simulator records what it publishes): one
    # per step, the last one "done"
    statuses = read_topic(path, interface.STATUS)
    running = [s.step for s in statuses if s.state == interface.STATE_RUNNING]
    assert running == list(range(1, round(T_END / 0.01) + 1))
    assert statuses[-1].state == interface.STATE_DONE and statuses[-1].intrusions == 0


def test_each_controller_reports_at_its_own_phase(completed_run):
    """A status every 10th step, machine j's at the steps k with k = j - 1 (mod 10): the 54
    statuses of a run spread over the steps instead of coming in one. The simulator takes
    them best effort (spm_sim.interface.STATUS_RECORDING_QOS): one lost on the wire would be
    missing from the file, so at most one missing per machine is allowed (none in any run so
    far)."""
    steps = round(T_END / 0.01)
    for j in (1, 2, 10, 11, N_MACHINES):
        expected = list(range((j - 1) % 10, steps + 1, 10))
        recorded = [s.last_step for s in read_topic(completed_run["mcap"],
                                                    MachineId(j).controller_status_topic)]
        assert set(recorded) <= set(expected) and len(recorded) >= len(expected) - 1, j


def test_ros_in_the_loop_gives_the_in_process_numbers(completed_run):
    snapshots = read_topic(completed_run["mcap"], interface.SNAPSHOT)
    scenario = load_scenario(SCENARIO)
    scenario = scenario.with_horizon(T_END)
    reference = run_closed_loop(scenario, PARAMS, kinds=["aec"] * N_MACHINES)
    ros = {name: np.array([getattr(s, name) for s in snapshots])
           for name in ("omega", "bus_v", "e_fd", "u", "q_e")}
    assert ros["u"].shape == reference.u.shape
    assert np.abs(ros["u"]).max() > 1e-4  # the controllers did act
    for name in ros:
        np.testing.assert_allclose(ros[name], getattr(reference, name), rtol=0, atol=1e-9,
                                   err_msg=name)


def wait_for_line(path: Path, text: str, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return True
        time.sleep(0.2)
    return False


def probe(env: dict[str, str], *args: str) -> dict:
    out = subprocess.run([sys.executable, str(HERE / "ros_graph_probe.py"), *args], env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def assert_local_information_graph(graph: dict, n_machines: int) -> None:
    """One controller node per machine, each subscribing to its own machine's measurement
    and operating point only and publishing its own command and status only (the ROS
    graph as ros_graph_probe.py prints it)."""
    controllers = {k: v for k, v in graph.items() if k.endswith("/controller")}
    assert len(controllers) == n_machines
    standard_subs = {interface.CLOCK, "/parameter_events"}
    standard_pubs = {"/rosout", "/parameter_events"}
    for machine in MachineId.all(n_machines):
        node = controllers[machine.controller_node]
        assert set(node["subscriptions"]) - standard_subs == {
            machine.measurement_topic, machine.operating_point_topic}
        assert set(node["publishers"]) - standard_pubs == {
            machine.command_topic, machine.controller_status_topic}


def test_local_information_graph_intruder_refused_and_ctrl_c_leaves_a_complete_file(tmp_path):
    out = tmp_path / "long.mcap"
    domain = free_domain_id()
    run = subprocess.Popen(launcher(SCENARIO, "--t-end", "30", "--output", str(out),
                                    "--domain-id", str(domain)),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for_line(out.with_suffix(".logs") / "simulator.log", "running", 300)
        env = observer_environment(domain)  # a tool watching the run: the whole graph
        graph = probe(env, "graph", str(N_MACHINES))
        intrusion = probe(env, "wrong-command", "5", "6")
    finally:
        run.send_signal(signal.SIGINT)
        stdout, stderr = run.communicate(timeout=180)
    assert run.returncode == 130, stdout + stderr[-3000:]
    assert_local_information_graph(graph, N_MACHINES)
    assert intrusion["matched"] >= 1
    # interrupted mid-run, the file is still complete (summary and footer) and readable
    assert out.read_bytes().endswith(MCAP_MAGIC)
    with out.open("rb") as fh:
        assert make_reader(fh).get_summary() is not None
    statuses = read_topic(out, interface.STATUS)
    assert any(5 in s.rejected_now for s in statuses), "wrong-index command not refused"
    snapshots = read_topic(out, interface.SNAPSHOT)
    assert len(snapshots) > 10
    # the intruder's u = 0.5 never applied (field forcing may take the genuine u past it)
    assert all(s.u[4] != 0.5 and s.u[5] != 0.5 for s in snapshots)
    assert processes_in_domain(domain) == []
    # `spm_aec analyze` marks the run interrupted, and refuses it with --strict
    analyze = [sys.executable, "-m", "spm_analysis.cli", "analyze", str(out), "--no-figures"]
    done = subprocess.run([*analyze, "--out", str(tmp_path / "a")], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0 and "(interrupted)" in done.stdout, done.stdout + done.stderr
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())["runs"][0]
    assert summary["interrupted"] is True and summary["complete"] is False
    strict = subprocess.run([*analyze, "--out", str(tmp_path / "s"), "--strict"],
                            capture_output=True, text=True, timeout=300)
    assert strict.returncode == 2 and "did not end" in strict.stderr


def test_a_killed_controller_costs_at_most_5_deadlines_and_a_restarted_one_rejoins(tmp_path):
    """Once declared lost (5 steps without an answer), the simulator stops waiting for it: the
    run loses 5 deadlines in all, not one per step."""
    out = tmp_path / "kill.mcap"
    domain = free_domain_id()
    deadline_s = 2.0  # a step that waited for the deadline took at least this long
    run = subprocess.Popen(launcher(SCENARIO, "--controller", "none", "--t-end", "4",
                                    "--deadline", str(deadline_s), "--output", str(out),
                                    "--spawn", "exec", "--domain-id", str(domain)),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sim_log = out.with_suffix(".logs") / "simulator.log"
    restarted = None
    try:
        assert wait_for_line(sim_log, "running", 300)
        victim = next(p for p in processes_in_domain(domain)
                      if b"machine_index:=7\0" in Path(f"/proc/{p}/cmdline").read_bytes())
        cmdline = Path(f"/proc/{victim}/cmdline").read_bytes().split(b"\0")[:-1]
        environ = dict(kv.split(b"=", 1) for kv in
                       Path(f"/proc/{victim}/environ").read_bytes().split(b"\0") if b"=" in kv)
        os.kill(victim, signal.SIGKILL)
        assert wait_for_line(sim_log, "machine 7: controller lost", 60)
        restarted = subprocess.Popen([c.decode() for c in cmdline],
                                     env={k.decode(): v.decode() for k, v in environ.items()},
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        assert wait_for_line(sim_log, "machine 7: controller answered again", 120)
        stdout, stderr = run.communicate(timeout=600)
    finally:
        if run.poll() is None:
            run.send_signal(signal.SIGINT)
            run.communicate(timeout=180)
        if restarted is not None and restarted.poll() is None:
            restarted.send_signal(signal.SIGINT)
            restarted.wait(timeout=60)
    assert run.returncode == 0, stdout + stderr[-3000:]
    assert "outcome: completed" in stdout
    statuses = read_topic(out, interface.STATUS)
    assert statuses[-1].missed_deadlines > 0
    missed_7 = [s.step for s in statuses if 7 in s.missed_now]
    assert len(missed_7) > 5  # counted while lost, every step
    waited = [s.step_wall_ms for s in statuses
              if s.state == interface.STATE_RUNNING and s.step_wall_ms >= 1e3 * deadline_s]
    assert len(waited) <= 5, waited
    assert processes_in_domain(domain) == []


def test_a_respawned_controller_rejoins_with_its_pre_fault_equilibrium(tmp_path):
    """--respawn: machine 7's controller, killed after the fault, is started again by the
    launcher and takes its equilibrium from the run's operating point (step 0), not from the
    mid-transient sample it joins at: its Ẽ_q = E'_q(t) - E'_q(0) afterwards."""
    out = tmp_path / "respawn.mcap"
    domain = free_domain_id()
    run = subprocess.Popen(launcher(SCENARIO, "--controller", "aec", "--t-end", "3",
                                    "--deadline", "0.5", "--respawn", "--spawn", "exec",
                                    "--output", str(out), "--domain-id", str(domain)),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    logs = out.with_suffix(".logs")
    try:
        assert wait_for_line(logs / "simulator.log", "event: ", 300)  # the fault
        time.sleep(1.0)  # into the transient
        victim = next(p for p in processes_in_domain(domain)
                      if b"machine_index:=7\0" in Path(f"/proc/{p}/cmdline").read_bytes())
        os.kill(victim, signal.SIGKILL)
        stdout, stderr = run.communicate(timeout=600)
    finally:
        if run.poll() is None:
            run.send_signal(signal.SIGINT)
            run.communicate(timeout=180)
    assert run.returncode == 0, stdout + stderr[-3000:]
    assert "respawned: controller_07 (1x)" in stdout
    joined = (logs / "controller_07.respawn1.log").read_text()
    assert "equilibrium from the run's operating point (step 0)" in joined, joined[-2000:]
    join_step = int(joined.split("joined the run at step ")[1].split(":")[0])
    e_q = np.array([s.e_q_prime[6] for s in read_topic(out, interface.SNAPSHOT)])
    assert abs(e_q[join_step] - e_q[0]) > 1e-3  # a mid-transient capture would show
    after = [s for s in read_topic(out, MachineId(7).controller_status_topic)
             if s.last_step >= join_step]
    assert len(after) >= 3
    for status in after:
        assert abs(status.e_q_tilde - (e_q[status.last_step] - e_q[0])) < 1e-9
    assert processes_in_domain(domain) == []


def forked_controllers(domain: int) -> list[int]:
    """Children of the launcher's fork server (spm_runtime.zygote) in this domain."""
    pids = processes_in_domain(domain)
    servers = {p for p in pids if b"zygote" in Path(f"/proc/{p}/cmdline").read_bytes()}
    children = []
    for p in pids:
        try:
            ppid = int(Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        if ppid in servers:
            children.append(p)
    return children


def unrecorded_run(domain: int, logs: Path, t_end: float) -> subprocess.Popen:
    """S2 launched without a recording, its logs in logs."""
    return subprocess.Popen(launcher(SCENARIO, "--no-record", "--t-end", str(t_end),
                                     "--domain-id", str(domain), "--log-dir", str(logs)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_a_controller_that_dies_during_start_up_stops_the_run_at_once(tmp_path):
    domain = free_domain_id()
    logs = tmp_path / "logs"
    run = unrecorded_run(domain, logs, t_end=0.5)
    try:
        give_up = time.monotonic() + 120
        victims: list[int] = []
        while not victims and run.poll() is None and time.monotonic() < give_up:
            victims = forked_controllers(domain)
            time.sleep(0.05)
        assert victims, "no controller process appeared"
        os.kill(victims[0], signal.SIGKILL)  # the first one forked: long before step 0
        stdout, stderr = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.send_signal(signal.SIGINT)
            run.communicate(timeout=180)
    assert run.returncode == 4, stdout + stderr[-3000:]
    assert "before the run started" in stderr
    assert "outcome: handshake failed" in stdout
    notes = [p.read_text() for p in logs.glob("controller_*.log")]
    assert any(f"process {victims[0]} ended: killed by signal 9 (SIGKILL)" in text
               for text in notes)
    assert processes_in_domain(domain) == []


def test_an_unrecorded_run_makes_snapshots_for_a_reader_that_comes(tmp_path):
    """Without a recording nobody reads /grid/snapshot and the simulator does not make it;
    a reader that subscribes mid-run gets every step's snapshot from then on."""
    domain = free_domain_id()
    logs = tmp_path / "logs"
    run = unrecorded_run(domain, logs, t_end=30)
    try:
        assert wait_for_line(logs / "simulator.log", "running", 300)
        got = probe(observer_environment(domain), "snapshots", "30")
    finally:
        run.send_signal(signal.SIGINT)
        stdout, stderr = run.communicate(timeout=180)
    assert run.returncode == 130, stdout + stderr[-3000:]
    steps = got["steps"]
    assert len(steps) == 30, steps
    assert steps == list(range(steps[0], steps[0] + 30)), steps  # none skipped once matched
    assert steps[0] > 0  # it came mid-run


def test_a_bad_parameters_file_is_a_clear_error_and_starts_nothing(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    aec:\n      c1: [oops\n")
    typo = tmp_path / "typo.yaml"
    typo.write_text("/**:\n  ros__parameters:\n    aec:\n      c_1: 2.0\n")
    for path in (bad, typo):
        result = subprocess.run(launcher(SCENARIO, "--params", str(path), "--output",
                                         str(tmp_path / "never.mcap")),
                                capture_output=True, text=True, timeout=300)
        assert result.returncode == 2
        assert str(path) in result.stderr
        assert not (tmp_path / "never.logs").exists()
    assert "c_1" in result.stderr


def test_a_controller_for_a_machine_that_does_not_exist_refuses_to_start(ros_env):
    result = subprocess.run(
        [sys.executable, "-m", "spm_runtime.controller_node", "--ros-args", "-p",
         "machine_index:=60", "-p", "n_machines:=54"],
        env=ros_env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert "machine_index" in result.stderr and "1..54" in result.stderr


def test_a_nan_measurement_leaves_a_live_controller_holding_its_last_output(ros_env, processes,
                                                                           tmp_path):
    key = write_key_file(tmp_path / "run.key", RunKeys.fresh())
    processes.start([sys.executable, "-m", "spm_runtime.controller_node", "--ros-args",
                     "-r", "__ns:=/machine_03", "-p", "machine_index:=3",
                     "-p", f"auth.key_file:={key}"], ros_env)
    answers = probe(ros_env, "bad-measurement", "3", str(key))
    assert set(answers) == {"0", "1"}
    assert answers["0"]["status"] == 0 and answers["0"]["rejected"] == 0
    assert answers["1"]["status"] == 1  # STATUS_HELD
    assert answers["1"]["u"] == answers["0"]["u"]
    assert answers["1"]["rejected"] == 1


@pytest.mark.parametrize("recorder, writer", [("process", b"output:="),
                                              ("inprocess", b"record:=")])
def test_a_killed_recorder_leaves_every_complete_chunk_readable(tmp_path, recorder, writer):
    """The recorder process, or the simulator recording in-process, SIGKILLed mid-run: the
    run's outcome says so (a run that completes without its recording is "recording
    incomplete", exit 5), with what the file holds and how to complete it."""
    out = tmp_path / "killed.mcap"
    domain = free_domain_id()
    run = subprocess.Popen(launcher(SCENARIO, "--controller", "none", "--composed",
                                    "--t-end", "30", "--output", str(out),
                                    "--recorder", recorder, "--domain-id", str(domain)),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for_line(out.with_suffix(".logs") / "simulator.log", "running", 300)
        time.sleep(5)  # a few MiB: several chunks written
        victim = next(p for p in processes_in_domain(domain)
                      if writer in Path(f"/proc/{p}/cmdline").read_bytes())
        os.kill(victim, signal.SIGKILL)
        stdout, stderr = run.communicate(timeout=600)
    finally:
        if run.poll() is None:
            run.send_signal(signal.SIGINT)
            run.communicate(timeout=180)
    if recorder == "process":  # the run went on to its end without its recording
        assert run.returncode == 5, stdout + stderr[-3000:]
        assert "outcome: recording incomplete" in stdout
        assert "exited during the run: recorder (code -9)" in stdout
        assert "recorder exited (code -9) during the run: the recording is incomplete" in stderr
    else:  # the writer was the simulator: the run ended with it
        assert run.returncode == 128 + signal.SIGKILL, stdout + stderr[-3000:]
        assert "outcome: simulator killed by signal 9 (SIGKILL)" in stdout
    assert f"recording: {out} has no footer; a stream reader gets" in stdout
    assert "spm_aec bag recover" in stdout
    # the writer never finished: no footer, so the file does not end with the MCAP magic
    assert not out.read_bytes().endswith(MCAP_MAGIC)
    partial = read_run(out, allow_incomplete=True)
    assert not partial.complete
    steps = len(partial.t)
    assert steps > 20
    assert np.all(np.diff(partial.t) > 0)
    assert processes_in_domain(domain) == []
    # `spm_aec bag recover` turns it into a complete file that seeking readers open
    fixed = tmp_path / "recovered.mcap"
    done = subprocess.run([sys.executable, "-m", "spm_analysis.cli", "bag", "recover",
                           str(out), str(fixed)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert fixed.read_bytes().endswith(MCAP_MAGIC)
    recovered = read_run(fixed, allow_incomplete=False)
    assert len(recovered.t) == steps and recovered.metadata.scenario_name == SCENARIO
    assert len(read_topic(fixed, interface.SNAPSHOT)) == steps  # rosbags opens it


def test_realtime_mode_is_paced_by_the_wall_clock(tmp_path):
    stats = tmp_path / "stats.json"
    result = subprocess.run(
        launcher(SCENARIO, "--mode", "realtime", "--composed", "--no-record", "--t-end", "1.0",
                 "--stats-json", str(stats), "--log-dir", str(tmp_path / "logs")),
        capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr[-3000:]
    figures = json.loads(stats.read_text())
    assert figures["steps"] == 100
    # paced: 1 s of simulated time never runs in less than ~1 s of wall time
    assert figures["running_s"] >= 0.95
    # the lag distribution (from the simulator's last status) in the figures and the summary
    lags = figures["realtime"]["lag_ms"]
    assert set(lags) == {"p50", "p99", "p99.9", "max"}
    assert 0 <= lags["p50"] <= lags["p99"] <= lags["p99.9"] <= lags["max"]
    assert figures["realtime"]["overruns"] >= 0
    assert f"max lag {lags['max']:.1f} ms" in result.stdout


def test_realtime_run_that_falls_behind_ends_with_its_own_exit_code(tmp_path):
    """--max-lag: a plant made to run 20 times faster than the wall clock (0.5 ms periods
    for 4-5 ms steps) falls behind at once; the run ends with EXIT_REALTIME_LOST, says why,
    and its recording and step trace are complete."""
    out, stats, trace = tmp_path / "behind.mcap", tmp_path / "stats.json", tmp_path / "t.csv"
    result = subprocess.run(
        launcher(SCENARIO, "--mode", "realtime", "--composed", "--t-end", "1.0",
                 "--realtime-factor", "20", "--max-lag", "0.05", "--output", str(out),
                 "--trace", str(trace), "--stats-json", str(stats)),
        capture_output=True, text=True, timeout=300)
    assert result.returncode == EXIT_REALTIME_LOST, result.stdout + result.stderr[-3000:]
    assert "outcome: fell behind real time" in result.stdout
    figures = json.loads(stats.read_text())
    realtime = figures["realtime"]
    assert realtime["lag_ms"]["max"] > 50.0 and realtime["overruns"] >= figures["steps"] > 0
    recorded = read_run(out, allow_incomplete=False)
    final = read_topic(out, interface.STATUS)[-1]
    assert final.state == final.STATE_ERROR and "fell behind real time" in final.message
    assert final.max_lag_ms == pytest.approx(realtime["lag_ms"]["max"])
    assert final.lag_p50_ms == pytest.approx(realtime["lag_ms"]["p50"])
    assert 0 < len(recorded.t) <= figures["steps"] + 1
    rows = read_trace(trace)
    # a row a step that ran, each within the limit; the one that would have started later
    # than that is not a row
    assert len(rows["step"]) == figures["steps"]
    assert np.max(rows["lag"]) <= 50.0 < final.max_lag_ms


def recorded_topics(path: Path) -> dict[str, tuple[str, str, str]]:
    """topic -> (schema name, schema encoding + text digest, message encoding)."""
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    out = {}
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        out[channel.topic] = (schema.name, schema.encoding + schema.data.decode(),
                              channel.message_encoding)
    return out


def test_in_process_recording_writes_what_the_recorder_process_writes(tmp_path):
    """Same profile, topics, schemas, metadata keys and snapshots from the simulator's own
    writer as from the recorder process (the independent observer)."""
    files = {}
    for recorder in ("inprocess", "process"):
        files[recorder] = tmp_path / f"{recorder}.mcap"
        result = subprocess.run(
            launcher(SCENARIO, "--composed", "--t-end", "3", "--recorder", recorder,
                     "--output", str(files[recorder]), "--domain-id", str(free_domain_id())),
            capture_output=True, text=True, timeout=300)
        assert result.returncode == 0, result.stdout + result.stderr[-3000:]
    mine, theirs = (recorded_topics(files[k]) for k in ("inprocess", "process"))
    assert mine == theirs
    assert len(mine) == 4 + 4 * N_MACHINES
    metadata = {}
    for key, path in files.items():
        with path.open("rb") as fh:
            reader = make_reader(fh)
            assert reader.get_header().profile == "ros2"
            metadata[key] = {m.name: set(m.metadata) for m in reader.iter_metadata()}
    assert metadata["inprocess"] == metadata["process"]
    snapshots = {k: read_topic(p, interface.SNAPSHOT) for k, p in files.items()}
    assert [s.step for s in snapshots["inprocess"]] == list(range(301))
    for path in files.values():  # every status of the run, in both files
        running = [s.step for s in read_topic(path, interface.STATUS)
                   if s.state == interface.STATE_RUNNING]
        assert running == list(range(1, 301)), path.name
    for a, b in zip(snapshots["inprocess"], snapshots["process"], strict=True):
        assert list(a.u) == list(b.u) and list(a.bus_v) == list(b.bus_v)
    # every command the simulator took is in its own file, each step's measurement once
    with AnyReader([files["inprocess"]]) as bag:
        counts = {c.topic: c.msgcount for c in bag.connections}
    assert counts[MachineId(9).measurement_topic] == 301
    assert counts[MachineId(9).command_topic] >= 301
    # the commands the simulator recorded off its direct routes (each controller's tagged
    # image, made for the recording) are those the recorder process received through DDS:
    # the same fields, a tag of the run's size on each (the run ids and keys are the runs' own)
    def first_commands(path: Path, machine: int) -> dict[int, tuple]:
        first: dict[int, tuple] = {}
        for c in read_topic(path, MachineId(machine).command_topic):
            assert len(c.auth_tag) == 32 and any(c.auth_tag) and len(c.run_id) == 16
            first.setdefault(c.step, (c.u, c.status, c.controller_kind, c.controller_id,
                                      c.rejected_inputs, c.header.stamp.sec,
                                      c.header.stamp.nanosec, c.header.frame_id))
        return first
    for j in (1, N_MACHINES):
        recorded = first_commands(files["inprocess"], j)
        assert sorted(recorded) == list(range(301))
        assert recorded == first_commands(files["process"], j)
    # composed, the lockstep's messages take direct routes between the nodes (spm_runtime
    # .routes) unless a topic has an observer outside the process: the recorder process is
    # one on every topic, and it received every measurement and command through DDS
    with AnyReader([files["process"]]) as bag:
        observed = {c.topic: c.msgcount for c in bag.connections}
    for j in (1, 9, N_MACHINES):
        assert observed[MachineId(j).measurement_topic] >= 301
        assert observed[MachineId(j).command_topic] >= 301
        assert observed[MachineId(j).controller_status_topic] >= 30


def test_lost_samples_are_re_sent_and_the_run_stays_exact(tmp_path):
    """A fifth of the simulator's measurement sends and command receipts dropped (a seeded
    test hook): every loss is re-sent, none skipped, the numbers are the in-process loop's."""
    out, stats = tmp_path / "lossy.mcap", tmp_path / "stats.json"
    result = subprocess.run(
        launcher(SCENARIO, "--composed", "--t-end", str(T_END), "--drop-fraction", "0.2",
                 "--deadline", "30", "--output", str(out), "--stats-json", str(stats),
                 "--domain-id", str(free_domain_id())),
        capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr[-3000:]
    figures = json.loads(stats.read_text())
    assert figures["missed_deadlines"] == 0
    resent = int(figures["message"].split(" samples re-sent")[0].rsplit(" ", 1)[1])
    assert resent > 0.2 * N_MACHINES * figures["steps"]  # about 36 % of the samples
    snapshots = read_topic(out, interface.SNAPSHOT)
    scenario = load_scenario(SCENARIO)
    scenario = scenario.with_(t_end=T_END, events=[e for e in scenario.events if e.t <= T_END])
    reference = run_closed_loop(scenario, PARAMS, kinds=["aec"] * N_MACHINES)
    for name in ("omega", "bus_v", "e_fd", "u"):
        ros = np.array([getattr(s, name) for s in snapshots])
        np.testing.assert_allclose(ros, getattr(reference, name), rtol=0, atol=1e-9,
                                   err_msg=name)
