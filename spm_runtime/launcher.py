"""Launch a whole run: recorder + one controller process per machine + the simulator.

ros2cli and launch_ros are not on PyPI, so this is the project's launcher. It validates the
scenario and parameters before starting anything, starts every process on its own ROS domain
on loopback, shows the handshake and run progress from /grid/status, stops everything cleanly
on completion, error or Ctrl-C (the MCAP file is always closed), and prints a summary.

    spm_aec run [SCENARIO] [--controller KIND | DEFAULT,M=KIND,A-B=KIND] [--composed]
                [--output FILE.mcap]

Longer than 500 lines because the options, their validation before anything starts, the
process start-up and the summary are one command's contract; the processes' own bookkeeping
lives in spm_runtime.processes.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import rclpy
from ament_index_python.packages import get_package_prefix
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from spm_msgs.msg import SimulatorStatus

from aec_node.controllers import local_machine_params
from aec_node.kinds import assignment, kind_label, plant_scenario
from aec_node.settings import read_parameters_file, settings_for_node
from spm_runtime.auth import (
    KEY_FILE_PARAMETER,
    machine_key_path,
    private_directory,
    private_key_file,
    remove_private_directory,
    remove_private_key_file,
    run_key_file,
    write_machine_key_files,
)
from spm_runtime.controller_node import (
    CALLBACK_LOOP_FLAG,
    LEAN_FLAG,
    NO_PARAMETER_SERVICES_FLAG,
)
from spm_runtime.dds import (
    DISCOVERY_MODES,
    MAX_DOMAIN_ID,
    free_domain_id,
    ros_environment,
    run_peers_profile,
    write_discovery_profile,
    write_profile,
)
from spm_runtime.deployment import Deployment, deployment_for_run
from spm_runtime.exit_codes import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_RECORDING,
    outcome_text,
)
from spm_runtime.links import check_scenario_links
from spm_runtime.live import DEFAULT_HOST, DEFAULT_PORT, LiveAddress, address_problem
from spm_runtime.lockstep import LAG_PERCENTILES, lag_field
from spm_runtime.processes import (
    DISCOVERY_PROCESS,
    ChildDeaths,
    ProcessSet,
    exit_status,
    pss_mb,
)
from spm_runtime.qos import STATUS_QOS
from spm_runtime.realtime_os import REALTIME_GIL_INTERVAL_S, REALTIME_PRIORITY, RealtimeOptions
from spm_runtime.recorder import recording_problem
from spm_runtime.routes import TRANSPORT_PARAMETER, TRANSPORTS
from spm_runtime.shm import remove_stale_fastdds_segments
from spm_runtime.spin import LOOPS, StopRequest, TakeLoop
from spm_runtime.wire import WIRES
from spm_sim import interface
from spm_sim.dynamics import case_machine_data
from spm_sim.interface import CONTROLLER_NODE, MachineId
from spm_sim.paths import PACKAGE, config_dir
from spm_sim.scenario import Scenario, load_scenario
from spm_sim.simulator import Simulator
from spm_sim.spm_model import EXCITER_INPUTS

LOG = logging.getLogger("spm_aec.launch")
# launched controllers: lean nodes answering from the middleware's callbacks or served by a
# wait-set loop (spm_runtime.spin), or the executor with the endpoints ros2 run nodes have
CONTROLLER_LOOPS = ("callback", "waitset", "executor")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="spm_aec run", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", nargs="?", default="s2_fault_bus1",
                   help="scenario file or name under config/scenarios (default: s2_fault_bus1)")
    p.add_argument("--controller", metavar="KINDS",
                   help="controller kind of every machine (aec, rnc, none or an installed "
                        "package's: aec_node.kinds), or per machine DEFAULT,M=KIND,A-B=KIND "
                        "(e.g. aec,7=pss,10-12=rnc); default: the scenario's")
    p.add_argument("--params", default=None,
                   help="controllers' ROS parameters file (default: config/controllers.yaml)")
    p.add_argument("--output", type=Path, default=None,
                   help="MCAP file to write (default: runs/<scenario>_<kind>_<time>.mcap)")
    p.add_argument("--recorder", choices=RECORDERS, default=None,
                   help="who writes the MCAP file: the simulator itself (inprocess, default), "
                        "a recorder process subscribing to every topic (process: the "
                        "independent observer), or nobody (none)")
    p.add_argument("--no-record", action="store_true", help="run without recording "
                   "(--recorder none)")
    p.add_argument("--live", type=int, nargs="?", const=DEFAULT_PORT, default=None,
                   metavar="PORT",
                   help=f"serve the run live over Foxglove's WebSocket protocol on PORT "
                        f"(default {DEFAULT_PORT}; docs/live-view.md): the recording's "
                        "messages, from the process that records")
    p.add_argument("--live-host", default=None, metavar="HOST",
                   help=f"the address --live listens on (default {DEFAULT_HOST}, loopback "
                        "only; 0.0.0.0 for every interface)")
    p.add_argument("--composed", action="store_true",
                   help="the simulator and all controllers as nodes of one process "
                   "(fast batch runs)")
    p.add_argument("--exciter-input", choices=EXCITER_INPUTS, default=None,
                   help="override the scenario's exciter_input: where u enters (controller_es: "
                        "the controller is the excitation system, the paper's Table I)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default=None)
    p.add_argument("--realtime-factor", type=float, default=None, metavar="F",
                   help="realtime: the plant runs F times faster than the wall clock "
                        "(period dt_control / F; default 1)")
    p.add_argument("--max-lag", type=float, default=None, metavar="S",
                   help="realtime: end the run (exit code 6, 'fell behind real time') when a "
                        "step starts more than S seconds after its tick (default: no limit)")
    p.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="the simulator's loop thread at SCHED_FIFO priority N (1-99; 0: the "
                        "default scheduler) where permitted, a warning where not (default: "
                        f"{REALTIME_PRIORITY} in realtime mode, 0 in lockstep; "
                        "docs/performance.md, 'Realtime')")
    p.add_argument("--cpus", default=None, metavar="LIST",
                   help="pin the simulator's loop thread to these CPUs (e.g. 1 or 0,1)")
    p.add_argument("--gil-interval", type=float, default=None, metavar="S",
                   help="the simulator process's GIL switch interval (sys.setswitchinterval): "
                        "how long its loop can wait for the interpreter held by another of "
                        f"its threads (default: {REALTIME_GIL_INTERVAL_S:g} s in realtime "
                        "mode, Python's 0.005 s in lockstep)")
    p.add_argument("--lock-memory", action="store_true",
                   help="lock the simulator's memory (mlockall) where permitted")
    p.add_argument("--trace", type=Path, default=None, metavar="FILE",
                   help="write the simulator's per-step trace here (CSV: lag, phases, "
                        "solver, garbage collector, recording; scripts/realtime_trace.py)")
    p.add_argument("--t-end", type=float, default=None, help="override the scenario horizon, s")
    p.add_argument("--deadline", type=float, default=None,
                   help="per-step wall-clock deadline for the commands, s")
    p.add_argument("--clock-every", type=int, default=None, metavar="N",
                   help="publish /clock every N-th sample (simulator default: 10)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID (default: a random one not in use here)")
    p.add_argument("--log-dir", type=Path, default=None,
                   help="where each process's log goes (default: next to the output)")
    p.add_argument("--handshake-timeout", type=float, default=None,
                   help="seconds to wait for every controller to answer step 0")
    p.add_argument("--spawn", choices=("fork", "exec"), default="fork",
                   help="controller processes forked from a pre-imported server (fast start-up, "
                        "default) or each started as `ros2 run spm_aec controller` would")
    p.add_argument("--respawn", action="store_true",
                   help="start a controller process that dies during the run again (it rejoins "
                        "with the run's operating point as its equilibrium)")
    p.add_argument("--stats-json", type=Path, default=None,
                   help="write the run's measured figures (start-up, steps/s, memory) here")
    p.add_argument("--dds-profile", type=Path, default=None,
                   help="Fast DDS XML profile for every process (default: "
                        "config/dds/fastdds_localhost.xml with --discovery)")
    p.add_argument("--discovery", choices=DISCOVERY_MODES, default=None,
                   help="how the run's participants find each other on this host: server "
                        "(default with controller processes: a discovery server process, "
                        "every other one its client) or peers (default --composed, and the "
                        "previous design: each probes 160 participant ports of 127.0.0.1); "
                        "tools watch either through `spm_aec observe DOMAIN`. Runs across "
                        "hosts and --dds-profile use their profile's discovery")
    p.add_argument("--deployment", type=Path, default=None, metavar="FILE",
                   help="a run across hosts (docs/network.md): start the simulator host's "
                        "share; `spm_aec host --deployment FILE --name HOST` on each other host")
    p.add_argument("--key-file", type=Path, default=None, metavar="FILE",
                   help="the run's key file (python -m spm_runtime.auth new FILE; "
                        "docs/security.md); default: a fresh one per run, removed at its end; "
                        "needed with --deployment")
    levers = p.add_argument_group(
        "runtime levers", "the previous design's choices, kept to measure against "
        "(scripts/bench_runtime.py) and as fall-backs; the defaults are the measured best")
    levers.add_argument("--wire", choices=WIRES, default="bytes",
                        help="lockstep messages as CDR bytes (default) or rclpy message objects")
    levers.add_argument("--lockstep-qos", choices=("best-effort", "reliable"),
                        default="best-effort",
                        help="measurement/command QoS: best effort with the lockstep's own "
                             "re-sends (default), or DDS reliability")
    levers.add_argument("--controller-loop", choices=CONTROLLER_LOOPS, default="callback",
                        help="launched controllers, nodes without /rosout, parameter-event "
                             "and /clock endpoints answering each sample in the middleware's "
                             "thread that received it (callback, default) or from a wait-set "
                             "loop (waitset); or the executor with those endpoints")
    levers.add_argument("--simulator-loop", choices=LOOPS, default="waitset",
                        help="how the simulator (and, composed, the controllers) are spun")
    levers.add_argument("--composed-transport", choices=TRANSPORTS, default="direct",
                        help="composed: lockstep messages straight between the nodes of the "
                             "process (direct, default; through DDS where a topic has an "
                             "observer outside it), or all through Fast DDS (dds)")
    levers.add_argument("--drop-fraction", type=float, default=0.0, metavar="F",
                        help="testing: drop a seeded fraction F of the simulator's measurement "
                             "sends and command receipts (the lockstep re-sends them)")
    return p


RECORDERS = ("inprocess", "process", "none")


@dataclass
class RunPlan:
    """Everything decided before a process is started."""

    scenario: Scenario
    kinds: list[str]
    params_file: Path
    machine_params: list[dict[str, float]]
    output: Path | None
    log_dir: Path
    domain_id: int
    composed: bool
    sim_overrides: dict[str, object] = field(default_factory=dict)
    stats_path: Path | None = None
    spawn: str = "fork"
    recorder: str = "inprocess"  # RECORDERS; "none" when output is None
    dds_profile: Path | None = None
    wire: str = "bytes"
    lockstep_reliable: bool = False
    controller_loop: str = "callback"  # CONTROLLER_LOOPS
    simulator_loop: str = "waitset"
    drop_fraction: float = 0.0
    deployment: Deployment | None = None  # a run across hosts; None: everything here
    host: str = ""  # the deployment's host whose share this process starts
    links_json: str = ""  # the run's link filters (a deployment's), for the simulator
    key_file: Path | None = None  # the run's key file (given, or made when the run starts)
    machine_keys: Path | None = None  # directory of the controllers' machine key files
    respawn: bool = False  # restart controllers that die during the run
    composed_transport: str = "direct"  # spm_runtime.routes.TRANSPORTS
    discovery: str = "server"  # DISCOVERY_MODES, or "profile" (--dds-profile, a deployment's)
    live: LiveAddress | None = None  # served live (spm_runtime.live) by the recording process

    @property
    def lean_controllers(self) -> bool:
        return self.controller_loop != "executor"

    @property
    def kind_label(self) -> str:
        return kind_label(self.kinds)

    @property
    def mode(self) -> str:
        """lockstep or realtime: --mode, else the scenario's runtime.mode."""
        return str(self.sim_overrides.get("mode", self.scenario.runtime.get("mode", "lockstep")))


def check_options(args: argparse.Namespace) -> None:
    """Every numeric option, before anything is loaded or started (ValueError, clear text)."""
    for name, value in (("--t-end", args.t_end), ("--deadline", args.deadline),
                        ("--handshake-timeout", args.handshake_timeout),
                        ("--max-lag", args.max_lag)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number of seconds > 0, got {value}")
    if args.realtime_factor is not None and not (math.isfinite(args.realtime_factor)
                                                 and args.realtime_factor > 0):
        raise ValueError(f"--realtime-factor must be a finite number > 0, got "
                         f"{args.realtime_factor}")
    # the simulator node's own check of its OS options, before anything is started
    RealtimeOptions(args.rt_priority or 0, RealtimeOptions.parse_cpus(args.cpus or ""),
                    gil_interval_s=args.gil_interval or 0.0)
    if args.clock_every is not None and args.clock_every < 1:
        raise ValueError(f"--clock-every must be an integer >= 1, got {args.clock_every}")
    if args.domain_id is not None and not 0 <= args.domain_id <= MAX_DOMAIN_ID:
        raise ValueError(f"--domain-id must be in 0..{MAX_DOMAIN_ID} (the range rclpy "
                         f"accepts), got {args.domain_id}")
    if args.output is not None and args.no_record:
        raise ValueError("--output and --no-record contradict each other")
    if args.output is not None and args.output.suffix != ".mcap":
        raise ValueError(f"--output must name an .mcap file, got {args.output}")
    if args.no_record and args.recorder not in (None, "none"):
        raise ValueError(f"--no-record contradicts --recorder {args.recorder}")
    check_live(args)
    if args.respawn and args.composed:
        raise ValueError("--respawn restarts controller processes: not with --composed")
    if not 0.0 <= args.drop_fraction < 1.0:
        raise ValueError(f"--drop-fraction must be in [0, 1), got {args.drop_fraction}")
    if args.dds_profile is not None and not args.dds_profile.is_file():
        raise ValueError(f"--dds-profile {args.dds_profile}: no such file")
    if args.discovery is not None and (args.dds_profile or args.deployment):
        raise ValueError("--discovery is for the shipped profile on one host: a --dds-profile "
                         "or --deployment run uses its own profile's discovery")
    if args.params is not None and not Path(args.params).is_file():
        raise ValueError(f"--params {args.params}: no such parameters file")
    if args.key_file is not None:
        run_key_file(args.key_file)  # KeyFileError (a ValueError): missing, malformed, open


def check_live(args: argparse.Namespace) -> None:
    """--live serves the recording's messages: it needs a recording and a port it can bind."""
    if args.live is None:
        if args.live_host is not None:
            raise ValueError("--live-host is the address of --live: give --live too")
        return
    if args.no_record or args.recorder == "none":
        raise ValueError("--live serves the recording's messages: not with --no-record or "
                         "--recorder none")
    problem = address_problem(LiveAddress(args.live_host or DEFAULT_HOST, args.live))
    if problem:
        raise ValueError(f"--live: {problem}")


def make_plan(args: argparse.Namespace) -> RunPlan:
    """Validate inputs (raises ValueError with a clear message) and decide the run."""
    check_options(args)
    scenario = load_scenario(args.scenario)
    if args.t_end is not None:
        scenario = scenario.with_horizon(args.t_end)  # a horizon the scenario cannot take
    if args.exciter_input is not None:
        scenario = scenario.with_(exciter_input=args.exciter_input)
    if args.controller is not None:
        try:
            kinds = assignment(args.controller, len(case_machine_data(scenario.case,
                                                                      scenario.dynamics)))
        except ValueError as exc:
            raise ValueError(f"--controller {args.controller}: {exc}") from exc
        scenario = scenario.with_controller_kinds(kinds)
    try:
        scenario = plant_scenario(scenario)  # each kind's role for the plant, said first
    except ValueError as exc:
        raise ValueError(f"--controller: {exc}") from exc
    params_file = Path(args.params) if args.params else config_dir() / "controllers.yaml"
    if not params_file.is_file():
        raise ValueError(f"{params_file}: no such parameters file")
    sim = Simulator(scenario)  # the whole initialization: a scenario that cannot start fails here
    machines = MachineId.all(sim.n_machines)
    try:
        document = read_parameters_file(params_file)  # parsed once, checked for every node
        for machine in machines:
            settings_for_node(document, node_name=machine.controller_node)
    except Exception as exc:  # yaml errors, unknown keys, bad values: all are input errors
        raise ValueError(f"{params_file}: {exc}") from exc
    kinds = [scenario.controller_kind(m.position) for m in machines]
    machine_params = [local_machine_params(scenario, m).to_dict() for m in machines]
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    label = kind_label(kinds)
    recorder = "none" if args.no_record else (args.recorder or "inprocess")
    output = None if recorder == "none" else (
        args.output or Path("runs") / f"{scenario.name}_{label}_{stamp}.mcap")
    log_dir = args.log_dir or (output.with_suffix(".logs") if output else
                                Path("runs") / f"{scenario.name}_{label}_{stamp}.logs")
    overrides: dict[str, object] = {}
    for key, value in (("mode", args.mode), ("t_end", args.t_end), ("deadline_s", args.deadline),
                       ("handshake_timeout_s", args.handshake_timeout),
                       ("clock_every", args.clock_every),
                       ("realtime_factor", args.realtime_factor), ("max_lag_s", args.max_lag),
                       ("trace", str(args.trace.resolve()) if args.trace else None),
                       ("rt_priority", args.rt_priority), ("cpus", args.cpus),
                       ("lock_memory", True if args.lock_memory else None),
                       ("gil_interval_s", args.gil_interval),
                       ("controller_kind", args.controller if label != "mixed" else None),
                       ("exciter_input", args.exciter_input)):
        if value is not None:
            overrides[key] = value
    if ({"max_lag_s", "realtime_factor"} & overrides.keys()
            and overrides.get("mode", scenario.runtime.get("mode")) != "realtime"):
        raise ValueError("--max-lag and --realtime-factor go with realtime mode (--mode "
                         "realtime, or the scenario's runtime.mode)")
    domain = args.domain_id if args.domain_id is not None else free_domain_id()
    check_scenario_links(scenario.runtime.get("links"), sim.n_machines, scenario.source)
    deployment, links_json = None, ""
    if args.deployment is not None:
        if args.composed:
            raise ValueError("--composed runs every controller in the simulator's process: "
                             "not with --deployment")
        deployment, links_json = deployment_for_run(args.deployment, sim.n_machines,
                                                    args.domain_id, scenario.runtime.get("links"))
        domain = deployment.domain_id
    if args.drop_fraction:
        overrides["drop_fraction"] = args.drop_fraction
    return RunPlan(scenario, kinds, params_file, machine_params, output, log_dir, domain,
                   args.composed, overrides, args.stats_json, args.spawn, recorder,
                   args.dds_profile, args.wire, args.lockstep_qos == "reliable",
                   args.controller_loop, args.simulator_loop, args.drop_fraction,
                   deployment, deployment.simulator if deployment else "", links_json,
                   key_file=args.key_file, respawn=args.respawn,
                   composed_transport=args.composed_transport,
                   discovery=discovery_mode(args),
                   live=None if args.live is None else LiveAddress(
                       args.live_host or DEFAULT_HOST, args.live))


def discovery_mode(args: argparse.Namespace) -> str:
    """A discovery server for runs of separate processes; a composed run (two or three
    participants) probes its peers: a server saves it nothing, and one composed run of four
    with a recorder process lost six of its endpoints in the server's relay for good
    (docs/design.md)."""
    if args.dds_profile is not None or args.deployment is not None:
        return "profile"
    return args.discovery or ("peers" if args.composed else "server")


def find_this_prefix() -> None:
    """Put this interpreter's prefix on AMENT_PREFIX_PATH when it holds an ament index (a venv
    with the ROS wheels, used without `activate`): what sourcing setup.bash would do."""
    index = Path(sys.prefix) / "share" / "ament_index"
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if index.is_dir() and sys.prefix not in prefixes:
        os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join([sys.prefix, *prefixes])


def executable(name: str) -> list[str]:
    """The command `ros2 run spm_aec NAME` would run (ament index), under this interpreter:
    every process of the run sees the packages the launcher sees (plug-in controller kinds
    installed in its environment among them)."""
    find_this_prefix()
    try:
        path = Path(get_package_prefix(PACKAGE)) / "lib" / PACKAGE / name
        if path.is_file() and os.access(path, os.X_OK):
            return [sys.executable, str(path)]
    except (LookupError, ValueError):
        pass
    raise FileNotFoundError(f"executable {name} of {PACKAGE} not found through the ament "
                            "index: run ./spm setup (or source your workspace)")


def ros_param(name: str, value: object) -> list[str]:
    """``-p name:=value``; the value is read as YAML, so a string goes double-quoted (a kind
    named nan, a path like 1.0, stay strings)."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float):
        text = repr(value)
    elif isinstance(value, str):
        text = json.dumps(value)
    else:
        text = str(value)
    return ["-p", f"{name}:={text}"]


def lockstep_params(plan: RunPlan) -> list[str]:
    """What simulator and controllers must agree on: the wire form and the QoS."""
    return ros_param("wire", plan.wire) + ros_param("lockstep_reliable", plan.lockstep_reliable)


def endpoints_flag(plan: RunPlan) -> str:
    """Lean controller nodes (no /rosout or parameter endpoints), or the executor without
    parameter services (the previous design)."""
    return LEAN_FLAG if plan.lean_controllers else NO_PARAMETER_SERVICES_FLAG


def controller_flags(plan: RunPlan) -> list[str]:
    """A launched controller's: its endpoints, and lean ones answering from the middleware's
    callbacks unless a wait-set loop was asked for."""
    callbacks = [CALLBACK_LOOP_FLAG] if plan.controller_loop == "callback" else []
    return [endpoints_flag(plan), *callbacks]


def controller_args(plan: RunPlan, machine: MachineId) -> list[str]:
    """ROS arguments of a machine's controller."""
    args = [*controller_flags(plan), "--ros-args", "-r", f"__ns:={machine.namespace}",
            "-r", f"__node:={CONTROLLER_NODE}", "--params-file", str(plan.params_file)]
    args += ros_param("start_type_description_service", False)
    args += ros_param("machine_index", int(machine)) + ros_param("n_machines", len(plan.kinds))
    args += ros_param("kind", plan.kinds[machine.position])
    args += ros_param("dt_control", float(plan.scenario.dt_control))
    # lean controllers take every time from the message stamps: no /clock subscription
    args += ros_param("use_sim_time", not plan.lean_controllers)
    args += lockstep_params(plan)
    # its own machine's key only (spm_runtime.auth): a leaked file gives away no other's
    args += ros_param(KEY_FILE_PARAMETER, str(machine_key_path(plan.machine_keys, machine)))
    for name, value in plan.machine_params[machine.position].items():
        args += ros_param(f"machine.{name}", float(value))
    return args


def composed_args(plan: RunPlan) -> list[str]:
    """The controllers' ROS arguments of the composed process (simulator_params follow)."""
    # the simulator's loop serves the composed process's controller nodes
    args = [endpoints_flag(plan), "--ros-args", "--params-file", str(plan.params_file)]
    machines = ",".join(str(int(m)) for m in MachineId.all(len(plan.kinds)))
    args += ["-p", f"machines:=[{machines}]"]
    if plan.kind_label == "mixed":  # each node its own kind, in the order of machines
        args += ros_param("kinds", ",".join(plan.kinds))
    args += ros_param("kind", plan.kinds[0]) + ros_param("n_machines", len(plan.kinds))
    args += ros_param("dt_control", float(plan.scenario.dt_control))
    args += ros_param("use_sim_time", not plan.lean_controllers)
    args += ros_param(TRANSPORT_PARAMETER, plan.composed_transport)
    return args + ros_param(KEY_FILE_PARAMETER, str(plan.key_file))


def simulator_args(plan: RunPlan) -> list[str]:
    return ["--ros-args", *simulator_params(plan)]


def simulator_params(plan: RunPlan) -> list[str]:
    args = ros_param("scenario", str(plan.scenario.source))
    # every machine's kind, as its controller has it (the plant depends on them)
    args += ros_param("controller_kinds", ",".join(plan.kinds))
    recorder_process = plan.recorder == "process"
    args += ros_param("wait_for_recorder", recorder_process)
    # the launcher's status node, and the recorder process when there is one
    args += ros_param("status_subscribers", 2 if recorder_process else 1)
    if plan.recorder == "inprocess":
        args += ros_param("record", str(plan.output)) + metadata_params(plan)
        args += live_params(plan)
    else:  # the plant's input limits (metadata_params has it too)
        args += ros_param("parameters_file", str(plan.params_file))
    args += lockstep_params(plan) + ros_param("loop", plan.simulator_loop)
    args += ros_param(KEY_FILE_PARAMETER, str(plan.key_file))
    for name, value in plan.sim_overrides.items():
        args += ros_param(name, value)
    if plan.links_json:  # a YAML double-quoted scalar: the parameter is the JSON text
        args += ["-p", f"links:={json.dumps(plan.links_json)}"]
    return args


def metadata_params(plan: RunPlan) -> list[str]:
    """What the recording's metadata record takes besides the scenario."""
    args = ros_param("controller_kind", plan.kind_label)
    args += ros_param("parameters_file", str(plan.params_file))
    return [*args, "-p", f"run_overrides:={json.dumps(json.dumps(plan.sim_overrides))}"]


def live_params(plan: RunPlan) -> list[str]:
    """The recording process's live server (spm_runtime.live), when the run is served."""
    if plan.live is None:
        return []
    return ros_param("live_port", plan.live.port) + ros_param("live_host", plan.live.host)


def recorder_args(plan: RunPlan) -> list[str]:
    args = ["--ros-args", *ros_param("output", str(plan.output))]
    args += ros_param("scenario", str(plan.scenario.source))
    # another run's messages on the domain are counted, not recorded (public: on the wire)
    args += ros_param("run_id", run_key_file(plan.key_file).run_label)
    args += ros_param("n_machines", len(plan.kinds))
    return args + metadata_params(plan) + live_params(plan)


class Progress:
    """Shows the handshake and run progress from /grid/status (one line, updated)."""

    def __init__(self, stream=sys.stderr) -> None:
        self.stream = stream
        self.tty = stream.isatty()
        self.last = None
        self.shown = None
        self.last_print = 0.0
        self.final = None
        self.running_since: float | None = None
        self.done_at: float | None = None

    def update(self, status) -> None:
        """A status taken (shown by :meth:`show`)."""
        self.last = status
        if status.state >= 1 and self.running_since is None:
            self.running_since = time.monotonic()
        if status.state >= 2:
            self.final = status
            self.done_at = self.done_at or time.monotonic()

    def show(self) -> None:
        """The newest status as the progress line: at most every 0.2 s on a terminal, every 5 s
        otherwise, and the run's end."""
        status = self.last
        if status is None or status is self.shown:
            return
        now = time.monotonic()
        if now - self.last_print < (0.2 if self.tty else 5.0) and status.state < 2:
            return
        self.last_print = now
        self.shown = status
        if status.state == 0:
            text = f"handshake: {status.machines_ready}/{status.machines_total} controllers ready"
        else:
            t = status.header.stamp.sec + status.header.stamp.nanosec * 1e-9
            text = (f"step {status.step}  t={t:.2f} s  real-time factor "
                    f"{status.real_time_factor:.2f}  missed {status.missed_deadlines}")
        if self.tty:
            self.stream.write("\r" + text.ljust(78))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def done(self) -> None:
        if self.tty and self.last is not None:
            self.stream.write("\n")


class StatusWatcher:
    """The launcher's own node: follows /grid/status. Created before any process starts, so
    it is discovered with everyone else and sees the run from its first step."""

    def __init__(self, env: dict[str, str], progress: Progress) -> None:
        self.progress = progress
        self.run_id: bytes | None = None  # set once the run's key file exists
        self.other_run = 0  # statuses of another run on the domain: counted, not shown
        # Fast DDS reads its profile from the environment: this process joins the run's
        # domain with the same settings as its children.
        for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION",
                    "FASTDDS_DEFAULT_PROFILES_FILE"):
            if key in env:
                os.environ[key] = env[key]
        # the launcher's own StopRequest handles Ctrl-C, so rclpy installs no handler here
        rclpy.init(args=["--ros-args", "--disable-stdout-logs"],
                   signal_handler_options=SignalHandlerOptions.NO)
        # no /rosout, parameter services or parameter events: one subscription, the fewest
        # entities to destroy at the end
        self.node = Node(interface.LAUNCHER_NODE, enable_rosout=False,
                         start_parameter_services=False)
        self.node.destroy_publisher(self.node._parameter_event_publisher)
        self.node._parameter_event_publisher = None
        self.node.create_subscription(SimulatorStatus, interface.STATUS, self.on_status,
                                      STATUS_QOS)
        # a wait set, every waiting status taken in one pass (rclpy's Python executor cost
        # about 2 ms of CPU per status, 1 status per step)
        self.loop = TakeLoop(sigint=False)
        self.loop.add_node(self.node)

    def on_status(self, status: SimulatorStatus) -> None:
        """This run's status to the progress line; another run's (two runs forced onto one
        domain) counted: its final status must not end this run's watch."""
        if self.run_id is not None and bytes(status.run_id) != self.run_id:
            self.other_run += 1
            return
        self.progress.update(status)

    def summary(self) -> str | None:
        if not self.other_run:
            return None
        return f"ignored {self.other_run} /grid/status messages of another run on the domain"

    def take_all(self, timeout: float) -> None:
        """Wait up to timeout for a status message, then take whatever is waiting."""
        self.loop.spin_once(timeout_sec=timeout)
        self.progress.show()

    def take_waiting(self) -> None:
        """Take every status waiting, without waiting (at most the subscription's depth: the
        newest ones, the last of a run among them)."""
        while self.loop.spin_once(timeout_sec=0):
            pass
        self.progress.show()

    def follow_for(self, seconds: float) -> None:
        """Sleep, then take what came meanwhile. While a run steps, a status comes every step:
        waking for each cost the launcher 0.3-0.5 ms of CPU per step (docs/design.md), taken
        from the two cores the run shares; the progress line needs a few a second."""
        time.sleep(max(0.0, seconds))
        self.take_waiting()

    def close(self) -> None:
        self.loop.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown()


CHILD_CHECK_S = 0.2


def watch(procs: ProcessSet, watcher: StatusWatcher, progress: Progress,
          stop: StopRequest, deaths: ChildDeaths) -> int | None:
    """Follow the run until the simulator exits (its exit code) or a stop is requested."""
    sim = procs.procs["simulator"]
    next_check = 0.0
    try:
        while sim.poll() is None and not stop.requested:
            if progress.running_since is None:  # each status as it comes: the first of the
                watcher.take_all(0.1)           # run times the start-up
            else:
                watcher.follow_for(next_check - time.monotonic())
            if progress.running_since is not None and not procs.memory_mb:
                procs.memory_mb = {name: pss_mb(p.pid) for name, p in procs.procs.items()}
            if time.monotonic() < next_check:  # the 54 children's /proc entries are looked
                continue                       # at 5 times a second
            next_check = time.monotonic() + CHILD_CHECK_S
            failed = deaths.check(procs, started=progress.running_since is not None)
            if failed is not None:
                return failed
        deaths.respawn = False  # the run is over: whoever died last is only noted
        deaths.check(procs, started=progress.running_since is not None)
        deadline = time.monotonic() + 1.0  # the last status messages
        while time.monotonic() < deadline and not stop.requested:
            watcher.take_all(0.05)
    finally:
        progress.done()
    return None if stop.requested else sim.returncode


def recording_outcome(plan: RunPlan, code: int) -> tuple[int, str | None]:
    """The run's exit code with its recording checked: a run that completed with an incomplete
    file (its writer died) is EXIT_RECORDING; the problem said either way."""
    if plan.output is None:
        return code, None
    problem = recording_problem(plan.output)
    if problem is not None and code == EXIT_OK:
        code = EXIT_RECORDING
    return code, problem


def summarize(plan: RunPlan, code: int, progress: Progress, wall: float, startup: float,
              notes: list[str] | None = None) -> str:
    final = progress.final or progress.last
    lines = [f"scenario {plan.scenario.name}, controllers {plan.kind_label} "
             f"({'composed' if plan.composed else f'{len(plan.kinds)} processes'}), "
             f"ROS_DOMAIN_ID {plan.domain_id}"]
    lines.append(f"outcome: {outcome_text(code)}")
    lines += notes or []
    if final is not None:
        t = final.header.stamp.sec + final.header.stamp.nanosec * 1e-9
        lines.append(f"steps {final.step}, simulated {t:.3f} s, missed deadlines "
                     f"{final.missed_deadlines}, real-time factor {final.real_time_factor:.2f}")
        if final.message:
            lines.append(f"message: {final.message}")
    lines.append(f"start-up to run {startup:.1f} s, wall time {wall:.1f} s")
    if plan.output:
        lines.append(f"output: {plan.output}")
    lines.append(f"logs: {plan.log_dir}")
    return "\n".join(lines)


def running_seconds(progress: Progress) -> float:
    """Wall time of the run after the handshake: the simulator's own figure (simulated time
    over its real-time factor) when the final status has it; otherwise as seen here, which
    is late by however long the first status took to arrive."""
    final = progress.final
    if final is not None and final.real_time_factor > 0:
        t = final.header.stamp.sec + final.header.stamp.nanosec * 1e-9
        return t / final.real_time_factor
    if progress.running_since is None:
        return float("nan")
    return (progress.done_at or time.monotonic()) - progress.running_since


def realtime_stats(final: SimulatorStatus | None) -> dict | None:
    """The run's lag distribution from the simulator's last status (SimulatorStatus)."""
    if final is None:
        return None
    lags = {name: getattr(final, lag_field(name)) for name in LAG_PERCENTILES}
    return {"overruns": final.overruns, "lag_ms": lags | {"max": final.max_lag_ms}}


def write_stats(plan: RunPlan, code: int, progress: Progress, procs: ProcessSet,
                startup: float, wall: float) -> None:
    final = progress.final or progress.last
    steps = final.step if final is not None else 0
    running = running_seconds(progress)
    controllers = [v for k, v in procs.memory_mb.items() if k.startswith("controller")]
    stats = {
        "scenario": plan.scenario.name, "kind": plan.kind_label, "composed": plan.composed,
        "recording": plan.output is not None, "exit_code": code, "steps": steps,
        "missed_deadlines": final.missed_deadlines if final is not None else None,
        "message": final.message if final is not None else "",
        "real_time_factor": final.real_time_factor if final is not None else float("nan"),
        "startup_s": startup, "wall_s": wall, "running_s": running,
        "steps_per_s": steps / running if running and running == running else float("nan"),
        "pss_mb": procs.memory_mb,
        "pss_mb_per_controller_process": sum(controllers) / len(controllers)
        if controllers else float("nan"),
        "realtime": realtime_stats(final) if plan.mode == "realtime" else None,
    }
    plan.stats_path.parent.mkdir(parents=True, exist_ok=True)
    plan.stats_path.write_text(json.dumps(stats, indent=1) + "\n")


def start_controllers(procs: ProcessSet, plan: RunPlan, stop: StopRequest) -> None:
    """One process per machine: forked from the zygote, or each started as ros2 run would."""
    if plan.spawn == "fork":
        procs.start_forked([(controller_process(m), controller_args(plan, m))
                            for m in machines_here(plan)])
        return
    for machine in machines_here(plan):
        if not stop.requested:
            procs.start(controller_process(machine),
                        executable("controller") + controller_args(plan, machine))


def machines_here(plan: RunPlan) -> list[MachineId]:
    """The machines whose controllers this host starts: all, or its deployment share."""
    if plan.deployment is None:
        return MachineId.all(len(plan.kinds))
    return plan.deployment.machines_of(plan.host, len(plan.kinds))


def run_environment(plan: RunPlan, role: str = "client") -> dict[str, str]:
    """Every process's environment: the run's domain and DDS profile (a deployment's, and the
    run's own, generated next to the logs); role: "client" (the run's processes), "server"
    (the discovery server's), "observer" (the recorder process: it sees the whole graph)."""
    profile = plan.dds_profile
    if plan.deployment is not None:
        profile = plan.deployment.write_profile(plan.log_dir, len(plan.kinds))
    if plan.discovery == "server":
        profile = write_discovery_profile(role, plan.domain_id, plan.log_dir)
    elif plan.discovery == "peers" and role != "observer":
        profile = write_profile(plan.log_dir / "fastdds_run.xml", run_peers_profile())
    env = ros_environment(plan.domain_id, many_participants=True, profile=profile)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def controller_process(machine: MachineId) -> str:
    """The launcher's name of a controller process (and of its log file)."""
    return f"controller_{int(machine):02d}"


def simulator_command(plan: RunPlan) -> list[str]:
    """The simulator; in composed mode with every controller as a node of its process."""
    if plan.composed:
        return executable("composed") + composed_args(plan) + simulator_params(plan)
    return executable("simulator") + simulator_args(plan)


def private_machine_keys(plan: RunPlan) -> Path | None:
    """The machine key files of this host's controller processes, derived from the run's key
    file, in a new private directory (removed at the end of the run); none in composed mode,
    whose controllers share the simulator's process and its run key file."""
    if plan.composed:
        return None
    return write_machine_key_files(run_key_file(plan.key_file), machines_here(plan),
                                   private_directory())


def launch(plan: RunPlan) -> int:
    env = run_environment(plan)
    procs = ProcessSet(env, plan.log_dir)
    t_start = time.monotonic()
    code: int | None = 1
    progress = Progress()
    stop = StopRequest()
    previous = stop.install()
    watcher = StatusWatcher(env, progress)
    deaths = ChildDeaths(respawn=plan.respawn)
    made_key_file = plan.key_file is None
    plan.key_file = plan.key_file or private_key_file()
    watcher.run_id = run_key_file(plan.key_file).run_id
    plan.machine_keys = private_machine_keys(plan)
    try:
        if plan.discovery == "server":  # first: every other participant is its client
            procs.start(DISCOVERY_PROCESS, executable("discovery_server"),
                        env=run_environment(plan, role="server"))
        if plan.recorder == "process":
            procs.start("recorder", executable("recorder") + recorder_args(plan),
                        env=run_environment(plan, role="observer"))
        # the simulator first: its imports and initialization overlap the controllers' start
        procs.start("simulator", simulator_command(plan))
        if not plan.composed:
            start_controllers(procs, plan, stop)
        if not stop.requested:
            LOG.info("started %d processes on ROS_DOMAIN_ID %d; logs in %s",
                     len(procs.procs), plan.domain_id, plan.log_dir)
            if plan.discovery == "server":
                LOG.info("to watch it: spm_aec observe %d -- ros2 topic list", plan.domain_id)
            if plan.live is not None:
                LOG.info("live: open %s in Foxglove (layout config/foxglove/layout.json)",
                         plan.live.url)
            code = watch(procs, watcher, progress, stop, deaths)
    finally:
        if stop.requested:
            code = None
            LOG.warning("interrupted: stopping every process")
        # the launcher's own participant first, while the others are still up: Fast DDS 3.2.3
        # can deadlock destroying entities while many remote participants leave at once
        # (docs/design.md), and 55 leave when the children stop
        watcher.close()
        procs.stop(procs.running("simulator"))
        procs.stop(procs.running("controller"))
        procs.stop(procs.running("recorder"))  # it drains what is in flight, then closes
        procs.stop(procs.running(DISCOVERY_PROCESS))  # last: nobody left to discover
        procs.close_zygote()
        remove_stale_fastdds_segments()
        if made_key_file:
            remove_private_key_file(plan.key_file)
        remove_private_directory(plan.machine_keys)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    code = EXIT_INTERRUPTED if code is None else exit_status(code)
    code, problem = recording_outcome(plan, code)
    notes = [note for note in (deaths.summary(), problem and f"recording: {problem}",
                               watcher.summary()) if note]
    wall = time.monotonic() - t_start
    startup = (progress.running_since or time.monotonic()) - t_start
    print(summarize(plan, code, progress, wall, startup, notes), flush=True)
    if plan.stats_path:
        write_stats(plan, code, progress, procs, startup, wall)
    return code


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="[launch] %(message)s")
    args = build_parser().parse_args(argv)
    try:
        plan = make_plan(args)
        if plan.deployment is not None and plan.key_file is None:
            raise ValueError("a run across hosts needs --key-file FILE (python -m "
                             "spm_runtime.auth new FILE), the other hosts its machine key "
                             "files (docs/network.md)")
    except (ValueError, FileNotFoundError) as exc:
        LOG.error("%s", exc)
        return 2
    return launch(plan)


if __name__ == "__main__":
    sys.exit(main())
