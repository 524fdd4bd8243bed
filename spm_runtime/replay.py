"""Replay a recorded run into live controller nodes and compare their commands (regression).

    spm_aec replay RUN.mcap [--machine J ...] [--params FILE] [--kind aec|rnc|none]
                            [--tolerance 1e-12]

The recorded /machine_NN/measurement messages are re-published, with their recorded values,
in step order into freshly started controller processes, one per machine, configured as the
launcher configures them (spm_runtime.launcher: make_plan, controller_args, executable,
ProcessSet) with the run's own scenario and, by default, the parameters recorded in the
file's metadata. Like the simulator's lockstep, the replay publishes /clock (the controllers
use sim time) and every machine's measurement of step k, waits for the answers to step k,
re-sends on a timeout (a controller answers a repeated step from its cache), then goes on to
k + 1. Each fresh command u is compared with the recorded command of the same step: the same
code and parameters must reproduce them exactly (CDR carries float64 bits unchanged), so the
default tolerance is 1e-12. The measurements are read with the schema the file carries, so a
recording of an older message layout (no tag, metadata without message_layout) replays
alike; each sample is sent in this version's layout, tagged with the replay's own key for the
recorded run id (the recorded tags were made with that run's secret, which is gone).

Exit status: 0 every machine reproduced its commands, 1 some did not (or did not answer),
2 unusable input (file, options).

    spm_aec replay RUN.mcap --live [PORT] [--speed F] [--once]

plays the recording back instead, every message at its recorded pace times F, through the
live server of `spm_aec run --live` (spm_runtime.playback; docs/live-view.md): no
controllers, a run to watch and scrub through in Foxglove.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from spm_msgs.msg import ExcitationCommand, MachineMeasurement

from aec_node.kinds import kind_names
from spm_runtime import launcher
from spm_runtime.auth import RunKeys, run_key_file, write_key_file, write_machine_key_files
from spm_runtime.cdr import cdr_decoder
from spm_runtime.dds import free_domain_id, ros_environment
from spm_runtime.launcher import RunPlan, controller_args, controller_process
from spm_runtime.live import DEFAULT_HOST, DEFAULT_PORT
from spm_runtime.mcap_format import METADATA_KEYS, METADATA_NAME, OPTIONAL_METADATA_KEYS
from spm_runtime.playback import PlaybackError, serve_recording
from spm_runtime.processes import ProcessSet
from spm_runtime.qos import CLOCK_QOS, COMMAND_QOS, MEASUREMENT_QOS
from spm_runtime.spin import make_executor
from spm_runtime.wire import tag_measurement
from spm_sim import interface
from spm_sim.interface import MachineId, machine_topic
from spm_sim.measurement import LocalMeasurement
from spm_sim.paths import config_dir
from spm_sim.trajectory import RunMetadata

LOG = logging.getLogger("spm_aec.replay")

DEFAULT_TOLERANCE = 1e-12
RESEND_S = 0.5


# ----------------------------------------------------------------------------- recording
@dataclass
class MachineRecording:
    """One machine's recorded traffic."""

    machine: int  # 1-based
    # step -> the sample as recorded (first copy), untagged: the replay tags it with its key
    measurements: dict[int, MachineMeasurement] = field(default_factory=dict)
    stamps: dict[int, int] = field(default_factory=dict)  # step -> stamp, ns
    commands: dict[int, tuple[float, int]] = field(default_factory=dict)  # step -> (u, status)
    kind: str = ""
    run_id: bytes = b""
    measurement_conflicts: int = 0  # steps recorded twice with different content
    command_conflicts: int = 0


@dataclass
class Recording:
    """What the replay takes from a recorded run: its metadata and, per machine, the
    measurements it was sent and the commands it answered."""

    path: Path
    metadata: RunMetadata
    machines: dict[int, MachineRecording]
    complete: bool = True
    run_id: bytes = b""  # the run id the measurements carry (the controllers must share it)

    @property
    def controller_kind(self) -> str:
        if self.metadata.controller_kind:
            return self.metadata.controller_kind
        kinds = {r.kind for r in self.machines.values() if r.kind}
        return kinds.pop() if len(kinds) == 1 else "unknown"


def read_recording(path: Path, machines: Iterable[int] | None) -> Recording:
    """One streaming pass over the file (a file cut short gives what was read before the
    cut): the spm_aec metadata record and the machines' measurement and command messages
    (measurements kept as raw CDR, to be re-sent as recorded)."""
    wanted = None if machines is None else set(machines)
    metadata = RunMetadata()
    recs: dict[int, MachineRecording] = {}
    complete = True
    with path.open("rb") as stream:
        reader = NonSeekingReader(stream, validate_crcs=True)
        try:
            for record in reader.iter_metadata():
                if record.name == METADATA_NAME:
                    metadata = RunMetadata(present=True, **{
                        k: str(record.metadata.get(k, ""))
                        for k in METADATA_KEYS + OPTIONAL_METADATA_KEYS})
        except (McapError, EOFError, ValueError) as exc:
            complete = False
            LOG.warning("%s: reading stopped early (%s)", path, exc)
    decoders: dict[int, Callable[[bytes], Any]] = {}  # by schema id: the file's own layout
    with path.open("rb") as stream:
        try:
            for schema, channel, message in NonSeekingReader(stream).iter_messages():
                found = machine_topic(channel.topic)
                if found is None or found[1] not in ("measurement", "command"):
                    continue
                machine, what = found
                if wanted is not None and int(machine) not in wanted:
                    continue
                rec = recs.setdefault(int(machine), MachineRecording(int(machine)))
                if schema.id not in decoders:
                    decoders[schema.id] = cdr_decoder(schema.name, schema.data.decode())
                decoded = decoders[schema.id](bytes(message.data))
                if what == "measurement":
                    _store_measurement(rec, decoded)
                else:
                    _store_command(rec, decoded)
        except (McapError, EOFError, ValueError) as exc:  # a file cut short: use what was read
            complete = False
            LOG.warning("%s: reading stopped early (%s)", path, exc)
    if wanted is not None:
        for j in wanted:
            recs.setdefault(j, MachineRecording(j))
    return Recording(path, metadata, dict(sorted(recs.items())), complete)


def _store_measurement(rec: MachineRecording, decoded: Any) -> None:
    """decoded: the message as the file's schema reads it (any layout)."""
    msg = MachineMeasurement(machine_index=int(decoded.machine_index), bus=int(decoded.bus),
                             step=int(decoded.step), run_id=list(bytes(decoded.run_id)),
                             **{q: float(getattr(decoded, q))
                                for q in LocalMeasurement.QUANTITIES})
    msg.header.frame_id = decoded.header.frame_id
    msg.header.stamp = Time(sec=int(decoded.header.stamp.sec),
                            nanosec=int(decoded.header.stamp.nanosec))
    if msg.machine_index != rec.machine:
        rec.measurement_conflicts += 1
        return
    if msg.step in rec.measurements:
        if rec.measurements[msg.step] != msg:
            rec.measurement_conflicts += 1
        return
    rec.measurements[msg.step], rec.run_id = msg, rec.run_id or bytes(msg.run_id)
    rec.stamps[msg.step] = msg.header.stamp.sec * interface.NS_PER_S + msg.header.stamp.nanosec


def _store_command(rec: MachineRecording, msg: Any) -> None:
    rec.kind = rec.kind or msg.controller_kind
    if msg.step in rec.commands and rec.commands[msg.step][0] != float(msg.u):
        rec.command_conflicts += 1
        return
    rec.commands.setdefault(msg.step, (float(msg.u), int(msg.status)))


# ----------------------------------------------------------------------------- comparison
@dataclass
class MachineResult:
    machine: int
    kind: str
    compared: int = 0
    max_du: float = 0.0
    worst_step: int | None = None
    status_mismatches: int = 0
    unanswered: int = 0  # steps without a fresh answer
    unrecorded: int = 0  # steps without a recorded command (not comparable)
    conflicts: int = 0  # recorded steps with two different contents (foreign traffic?)

    def add(self, step: int, fresh: tuple[float, int] | None,
            recorded: tuple[float, int] | None) -> None:
        if fresh is None:
            self.unanswered += 1
            return
        if recorded is None:
            self.unrecorded += 1
            return
        self.compared += 1
        du = abs(fresh[0] - recorded[0])
        if math.isnan(du):
            du = 0.0 if math.isnan(fresh[0]) and math.isnan(recorded[0]) else math.inf
        if du > self.max_du or self.worst_step is None:
            self.max_du, self.worst_step = max(du, self.max_du), step
        self.status_mismatches += fresh[1] != recorded[1]

    def reproduced(self, tolerance: float) -> bool:
        return (self.compared > 0 and self.max_du <= tolerance and not self.unanswered
                and not self.status_mismatches and not self.conflicts)

    def verdict(self, tolerance: float) -> str:
        if self.reproduced(tolerance):
            return "identical" if self.max_du == 0.0 else "reproduced"
        if self.compared == 0:
            return "NOT COMPARED"
        if self.unanswered:
            return "NO ANSWER"
        return "DIFFERENT"


def format_results(results: Sequence[MachineResult], tolerance: float) -> str:
    header = (f"{'machine':>7} {'kind':<5} {'steps':>6} {'max |du|':>11} {'at step':>7} "
              f"{'status!=':>8} {'missing':>7}  verdict")
    lines = [header, "-" * len(header)]
    for r in results:
        lines.append(f"{r.machine:>7} {r.kind:<5} {r.compared:>6} {r.max_du:>11.3e} "
                     f"{'-' if r.worst_step is None else r.worst_step:>7} "
                     f"{r.status_mismatches:>8} {r.unanswered:>7}  {r.verdict(tolerance)}")
    ok = sum(r.reproduced(tolerance) for r in results)
    lines.append(f"{ok} of {len(results)} machines reproduce their recorded commands "
                 f"(tolerance {tolerance:g})")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- set-up
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="spm_aec replay", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, help="recorded run (MCAP)")
    p.add_argument("--machine", type=int, nargs="+", action="extend", default=None,
                   metavar="J", help="machine(s) to replay, 1-based; repeated, they add up "
                                     "(default: all)")
    p.add_argument("--params", type=Path, default=None,
                   help="controllers' parameters file (default: the one recorded in the "
                        "run's metadata, else config/controllers.yaml)")
    p.add_argument("--kind", choices=kind_names(), default=None,
                   help="controller kind, any installed one (default: the recorded one)")
    p.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE,
                   help=f"max |u_replay - u_recorded| (default {DEFAULT_TOLERANCE:g})")
    p.add_argument("--step-timeout", type=float, default=30.0, metavar="S",
                   help="give up on a step after S s without every answer (default 30)")
    p.add_argument("--handshake-timeout", type=float, default=300.0, metavar="S",
                   help="wait at most S s for the controllers to start and answer step 0")
    p.add_argument("--spawn", choices=("fork", "exec"), default="fork",
                   help="controller processes forked from the launcher's fork server "
                        "(default) or each started as `ros2 run spm_aec controller`")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID (default: a random one not in use on this host)")
    p.add_argument("--log-dir", type=Path, default=None,
                   help="controllers' logs (default: RUN.replay_logs next to the run)")
    live = p.add_argument_group("playback", "the recording played to Foxglove instead "
                                "(docs/live-view.md): no controllers are started")
    live.add_argument("--live", type=int, nargs="?", const=DEFAULT_PORT, default=None,
                      metavar="PORT", help=f"serve the recording on PORT (default "
                                           f"{DEFAULT_PORT}) over Foxglove's WebSocket protocol")
    live.add_argument("--live-host", default=DEFAULT_HOST, metavar="HOST",
                      help=f"the address it listens on (default {DEFAULT_HOST})")
    live.add_argument("--speed", type=float, default=1.0, metavar="F",
                      help="F times the recorded pace (default 1)")
    live.add_argument("--once", action="store_true",
                      help="end when the recording has played to its end (default: serve "
                           "until Ctrl-C, a seek plays it again)")
    return p


class InputError(ValueError):
    """The run file or the options cannot be used."""


def params_file_for(run: Recording, given: Path | None, workdir: Path) -> Path:
    if given is not None:
        if not given.is_file():
            raise InputError(f"{given}: no such parameters file")
        return given
    if run.metadata.parameters_yaml.strip():
        path = workdir / "recorded_parameters.yaml"
        path.write_text(run.metadata.parameters_yaml)
        return path
    LOG.warning("%s: no parameters recorded; using config/controllers.yaml", run.path)
    return config_dir() / "controllers.yaml"


def make_replay_plan(run: Recording, args: argparse.Namespace, workdir: Path, log_dir: Path,
                     machines: Sequence[int]) -> RunPlan:
    """The launcher's RunPlan for the run's scenario (same machine parameters and ROS
    arguments as the recorded run's controllers got)."""
    if not run.metadata.scenario_yaml.strip():
        raise InputError(f"{run.path}: no scenario recorded in the metadata")
    scenario = workdir / f"{run.metadata.scenario_name or 'scenario'}.yaml"
    scenario.write_text(run.metadata.scenario_yaml)
    params = params_file_for(run, args.params, workdir)
    domain = args.domain_id if args.domain_id is not None else free_domain_id()
    ns = launcher.build_parser().parse_args(
        [str(scenario), "--params", str(params), "--no-record", "--log-dir", str(log_dir),
         "--domain-id", str(domain)])
    try:
        plan = launcher.make_plan(ns)
    except (ValueError, FileNotFoundError) as exc:
        raise InputError(str(exc)) from exc
    for j in machines:
        machine = MachineId(j)
        kind = args.kind or run.machines[j].kind or run.controller_kind
        if kind not in kind_names():
            raise InputError(f"machine {j}: recorded controller kind {kind!r} is not "
                             f"installed ({', '.join(kind_names())}); give --kind")
        plan.kinds[machine.position] = kind
    plan.key_file = replay_key_file(run, workdir)
    plan.machine_keys = write_machine_key_files(run_key_file(plan.key_file), machines,
                                                workdir / "keys")
    LOG.info("parameters %s, kinds %s, ROS_DOMAIN_ID %d", params,
             sorted({plan.kinds[MachineId(j).position] for j in machines}), plan.domain_id)
    return plan


def replay_key_file(run: Recording, workdir: Path) -> Path:
    """A key file with the recorded run's id (controllers take only that run's samples) and a
    fresh secret: the replay compares u, not the commands' tags."""
    run_ids = {r.run_id for r in run.machines.values() if any(r.run_id)}  # not all zero
    if len(run_ids) != 1:
        raise InputError(f"{run.path}: the measurements carry {len(run_ids)} run ids, expected "
                         "one (recorded by this version)")
    return write_key_file(workdir / "replay.key", RunKeys.fresh(run_ids.pop()))


def start_controllers(plan: RunPlan, machines: Sequence[int], spawn: str = "fork"
                      ) -> tuple[ProcessSet, dict[str, str]]:
    """One controller process per machine, started as the launcher starts them."""
    env = ros_environment(plan.domain_id, many_participants=True)
    env["PYTHONUNBUFFERED"] = "1"
    procs = ProcessSet(env, plan.log_dir)
    jobs = [(controller_process(MachineId(j)), controller_args(plan, MachineId(j)))
            for j in machines]
    if spawn == "fork":
        procs.start_forked(jobs)
    else:
        for name, args in jobs:
            procs.start(name, launcher.executable("controller") + args)
    return procs, env


def stop_controllers(procs: ProcessSet) -> None:
    procs.stop(procs.running())
    procs.close_zygote()


# ----------------------------------------------------------------------------- the replay
class Replayer:
    """The replay node: lockstep publisher of recorded measurements, collector of answers."""

    def __init__(self, recs: dict[int, MachineRecording], procs: ProcessSet,
                 keys: RunKeys) -> None:
        self.recs = recs
        self.procs = procs
        self.signers = {j: keys.signer(j) for j in recs}
        self.node = Node("replay")
        self.clock_pub = self.node.create_publisher(Clock, interface.CLOCK, CLOCK_QOS)
        self.pubs = {j: self.node.create_publisher(MachineMeasurement,
                                                   MachineId(j).measurement_topic,
                                                   MEASUREMENT_QOS)
                     for j in recs}
        self.subs = [self.node.create_subscription(
            ExcitationCommand, MachineId(j).command_topic,
            lambda msg, j=j: self.on_command(j, msg), COMMAND_QOS) for j in recs]
        self.executor = make_executor()
        self.executor.add_node(self.node)
        self.step: int | None = None
        self.answers: dict[int, tuple[float, int]] = {}

    def on_command(self, j: int, msg: Any) -> None:
        if msg.machine_index == j and msg.step == self.step and j not in self.answers:
            self.answers[j] = (float(msg.u), int(msg.status))

    def publish(self, step: int, machines: Iterable[int]) -> None:
        stamp = next(self.recs[j].stamps[step] for j in machines)
        sec, nanosec = divmod(stamp, interface.NS_PER_S)
        self.clock_pub.publish(Clock(clock=Time(sec=sec, nanosec=nanosec)))
        for j in machines:
            msg = self.recs[j].measurements[step]
            if not any(msg.auth_tag):  # tagged once, with the replay's key
                tag_measurement(msg, self.signers[j])
            self.pubs[j].publish(msg)

    def dead_controllers(self) -> list[str]:
        return [n for n, p in self.procs.procs.items() if p.poll() is not None]

    def run_step(self, step: int, machines: list[int], timeout: float
                 ) -> dict[int, tuple[float, int]]:
        """Publish step k until every machine answered it (or timeout); the answers."""
        self.step, self.answers = step, {}
        give_up = time.monotonic() + timeout
        while time.monotonic() < give_up:
            waiting = [j for j in machines if j not in self.answers]
            if not waiting:
                break
            self.publish(step, waiting)  # a repeat is answered from the controller's cache
            resend = min(give_up, time.monotonic() + RESEND_S)
            while time.monotonic() < resend and len(self.answers) < len(machines):
                self.executor.spin_once(timeout_sec=0.05)
            dead = self.dead_controllers()
            if dead:
                raise RuntimeError(f"controller process(es) exited: {dead}")
        return dict(self.answers)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def replay(recs: dict[int, MachineRecording], procs: ProcessSet, step_timeout: float,
           handshake_timeout: float, keys: RunKeys) -> dict[int, dict[int, tuple[float, int]]]:
    """All recorded steps in order; fresh answers per machine and step (samples tagged with
    keys, the replay's)."""
    steps = sorted(set().union(*(r.measurements for r in recs.values())))
    fresh: dict[int, dict[int, tuple[float, int]]] = {j: {} for j in recs}
    player = Replayer(recs, procs, keys)
    t0, last_report = time.monotonic(), 0.0
    try:
        for i, step in enumerate(steps):
            machines = [j for j, r in recs.items() if step in r.measurements]
            answers = player.run_step(step, machines, handshake_timeout if i == 0
                                      else step_timeout)
            if i == 0:
                LOG.info("handshake: %d/%d controllers answered step %d after %.1f s",
                         len(answers), len(machines), step, time.monotonic() - t0)
            for j, answer in answers.items():
                fresh[j][step] = answer
            if len(answers) < len(machines):
                LOG.error("step %d: no answer from machines %s; stopping the replay", step,
                          sorted(set(machines) - set(answers)))
                break
            if time.monotonic() - last_report > 5.0:
                LOG.info("step %d (%d/%d)", step, i + 1, len(steps))
                last_report = time.monotonic()
    finally:
        player.close()
    return fresh


def compare(recs: dict[int, MachineRecording], fresh: dict[int, dict[int, tuple[float, int]]],
            kinds: dict[int, str]) -> list[MachineResult]:
    results = []
    for j, rec in recs.items():
        result = MachineResult(j, kinds[j], conflicts=rec.measurement_conflicts
                               + rec.command_conflicts)
        for step in sorted(rec.measurements):
            result.add(step, fresh[j].get(step), rec.commands.get(step))
        results.append(result)
    return results


def _ros_process_environment(env: dict[str, str]) -> None:
    """This process joins the controllers' domain (as the launcher's watcher does)."""
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION",
                "FASTDDS_DEFAULT_PROFILES_FILE", "RMW_FASTRTPS_USE_QOS_FROM_XML"):
        if key in env:
            os.environ[key] = env[key]


def load_run(path: Path, machines: Sequence[int] | None) -> Recording:
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    run = read_recording(path, machines)
    if not run.machines:
        raise InputError(f"{path}: no machine measurements recorded")
    empty = [j for j, r in run.machines.items() if not r.measurements]
    if empty:
        raise InputError(f"{path}: no measurements recorded for machines {empty}")
    return run


def run_replay(args: argparse.Namespace) -> int:
    if args.machine is not None:
        try:
            machines_given = list(dict.fromkeys(int(MachineId(j)) for j in args.machine))
        except ValueError as exc:
            raise InputError(f"--machine: {exc}") from None
    else:
        machines_given = None
    run = load_run(args.run, machines_given)
    recs = run.machines
    machines = sorted(recs)
    with tempfile.TemporaryDirectory(prefix="spm_replay_") as tmp:
        workdir = Path(tmp)
        log_dir = args.log_dir or args.run.with_suffix(".replay_logs")
        plan = make_replay_plan(run, args, workdir, log_dir, machines)
        bad = [j for j in machines if j > len(plan.kinds)]
        if bad:
            raise InputError(f"--machine {bad}: the run has machines 1..{len(plan.kinds)}")
        kinds = {j: plan.kinds[MachineId(j).position] for j in machines}
        procs, env = start_controllers(plan, machines, args.spawn)
        _ros_process_environment(env)
        previous = signal.signal(signal.SIGINT, signal.default_int_handler)
        rclpy.init(args=["--ros-args", "--disable-stdout-logs"],
                   signal_handler_options=SignalHandlerOptions.NO)
        try:
            fresh = replay(recs, procs, args.step_timeout, args.handshake_timeout,
                           run_key_file(plan.key_file))
        except RuntimeError as exc:
            LOG.error("%s (logs: %s)", exc, log_dir)
            fresh = {j: {} for j in recs}
        finally:
            rclpy.try_shutdown()
            stop_controllers(procs)
            signal.signal(signal.SIGINT, previous)
        results = compare(recs, fresh, kinds)
    sys.stdout.write(format_results(results, args.tolerance) + "\n")
    return 0 if all(r.reproduced(args.tolerance) for r in results) else 1


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="[replay] %(message)s")
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    if not (args.tolerance >= 0):
        LOG.error("--tolerance must be >= 0")
        return 2
    try:
        if args.live is not None:
            return serve_recording(args)
        return run_replay(args)
    except (InputError, PlaybackError) as exc:
        LOG.error("%s", exc)
        return 2
    except KeyboardInterrupt:
        LOG.warning("interrupted")
        return 130


if __name__ == "__main__":
    sys.exit(main())
