#!/usr/bin/env python3
"""Benchmark of the ROS 2 runtime: where the CPU of a lockstep step goes, per lever.

Runs scenario S2 (AEC on all 54 machines) through the real launcher in several
configurations, interleaved (each repetition runs every configuration once, in a rotated
order, so that a change in the machine's load hits all of them alike), and prints per
configuration the medians of:

- the CPU account of the run, from /proc (utime + stime of every process of the run between
  the simulator's "running" and "done" log lines, divided by the steps): simulator, all
  controllers (per controller-step), recorder process, launcher; robust to other load on
  the machine, so it is the primary figure;
- lockstep steps/s (the simulator's own figure: secondary, it moves with the machine's load);
- start-up to step 0 (wall time, and the CPU every process of the run spent until then) and
  missed deadlines.

``--previous DIR`` adds the previous design side by side: DIR is a source tree of an earlier
version (``git archive <commit> | tar -x -C DIR``), run with this venv (PYTHONPATH=DIR).
``--realtime`` adds the realtime checks: 54 processes, and the composed process, paced to the
wall clock over 10 s of S2, with missed deadlines, overruns and the real-time factor. The
``realtime-*`` configurations are the same runs interleaved with the others, the previous
design's among them (``--realtime-t-end`` s each; the missed deadlines in the table's column).
The CPU by thread is printed for all processes, the simulator's and the controllers'.

    .venv/bin/python scripts/bench_runtime.py [--t-end 5] [--repeat 3] [--configs ...]
        [--previous DIR] [--realtime]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from spm_runtime.dds import free_domain_id, processes_in_domain

REPO = Path(__file__).resolve().parents[1]
TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")
N_MACHINES = 54

# name -> (launcher options, runs the previous design's tree)
CONFIGS: dict[str, tuple[list[str], bool]] = {
    "previous": (["--no-record"], True),
    "previous+rec": ([], True),
    "new": (["--no-record"], False),
    "new+rec": ([], False),
    "new+recorder-process": (["--recorder", "process"], False),
    "reliable-qos": (["--no-record", "--lockstep-qos", "reliable"], False),
    "message-objects": (["--no-record", "--wire", "messages"], False),
    "executor-loops": (["--no-record", "--controller-loop", "executor",
                        "--simulator-loop", "executor"], False),
    # the launched controllers served by a wait-set loop instead of answering from the
    # middleware's callbacks
    "waitset-loop": (["--no-record", "--controller-loop", "waitset"], False),
    "waitset-loop+rec": (["--controller-loop", "waitset"], False),
    "shm": (["--no-record", "--dds-profile", "{shm_profile}"], False),
    "peers-discovery": (["--no-record", "--discovery", "peers"], False),
    # the same exchange with u = 0 from every controller (kind none): what the AEC law and its
    # status diagnostics cost the controllers (the argument after the default one wins)
    "no-control-law": (["--no-record", "--controller", "none"], False),
    "previous-composed": (["--no-record", "--composed"], True),
    "previous-composed+rec": (["--composed"], True),
    # paced to the wall clock, interleaved with the rest (--realtime-t-end s each)
    "realtime-new": (["--no-record", "--mode", "realtime"], False),
    "realtime-new+rec": (["--mode", "realtime"], False),
    "realtime-previous": (["--no-record", "--mode", "realtime"], True),
    "realtime-previous+rec": (["--mode", "realtime"], True),
    "composed": (["--no-record", "--composed"], False),
    "composed+rec": (["--composed"], False),
    "composed-dds": (["--no-record", "--composed", "--composed-transport", "dds"], False),
    "composed-dds+rec": (["--composed", "--composed-transport", "dds"], False),
    "composed-peers-discovery": (["--no-record", "--composed", "--discovery", "peers"], False),
}
DEFAULT_CONFIGS = ("previous,previous+rec,new,new+rec,new+recorder-process,reliable-qos,"
                   "message-objects,executor-loops,waitset-loop,previous-composed,composed,composed+rec,composed-dds")
TARGETS = {"processes": 100.0, "composed": 300.0}  # steps/s, the runtime issue's targets


# ----------------------------------------------------------------------------- /proc
def proc_cpu_s(pid: int) -> float | None:
    """utime + stime of a process (all its threads, live and ended), s."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) * TICK_S


def proc_parent(pid: int) -> int | None:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return None


def process_class(pid: int, zygotes: set[int]) -> str:
    """simulator | controller | recorder | discovery | zygote | other, from the command line."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return "other"
    text = b" ".join(argv)
    if b"spm_runtime.zygote" in text:
        return "controller" if proc_parent(pid) in zygotes else "zygote"
    for name in (b"composed", b"simulator", b"recorder", b"controller", b"discovery_server"):
        if any(a.endswith(b"/" + name) or a == b"spm_runtime." + name for a in argv):
            return {b"composed": "simulator", b"discovery_server": "discovery"}.get(
                name, name.decode())
    return "other"


THREAD_CLASSES = (("dds.udp", "DDS receive"), ("dds.shm", "DDS receive"),
                  ("dds.asyn", "DDS send"), ("dds.ev", "DDS events"))


def thread_class(pid: int, tid: int, comm: str) -> str:
    """What a thread does, from its name (Fast DDS names its threads dds.<role>...)."""
    if tid == pid:
        return "Python main"
    return next((label for prefix, label in THREAD_CLASSES if comm.startswith(prefix)),
                "other threads")


def threads_cpu_s(pid: int, classify: Callable[[int, int, str], str] = thread_class
                  ) -> dict[str, float]:
    """CPU s of a process's live threads by thread class (``classify(pid, tid, comm)``;
    ended threads are not listed)."""
    out: dict[str, float] = {}
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return out
    for task in tasks:
        try:
            text = (task / "stat").read_text()
        except OSError:
            continue
        comm = text[text.index("(") + 1:text.rindex(")")]
        fields = text.rsplit(")", 1)[1].split()
        cls = classify(pid, int(task.name), comm)
        out[cls] = out.get(cls, 0.0) + (int(fields[11]) + int(fields[12])) * TICK_S
    return out


@dataclass
class CpuSnapshot:
    processes: dict[int, tuple[str, float]]  # pid -> (process class, CPU s)
    threads: dict[int, dict[str, float]]  # pid -> thread class -> CPU s


def run_processes(domain: int, launcher_pid: int) -> dict[int, str]:
    """The run's live processes (its ROS domain's, and the launcher) by process class."""
    pids = processes_in_domain(domain)
    zygotes = {p for p in pids if b"spm_runtime.zygote" in Path(f"/proc/{p}/cmdline")
               .read_bytes() and proc_parent(p) not in pids}
    return {**{pid: process_class(pid, zygotes) for pid in pids}, launcher_pid: "launcher"}


def cpu_snapshot(domain: int, launcher_pid: int) -> CpuSnapshot:
    out = CpuSnapshot({}, {})
    for pid, cls in run_processes(domain, launcher_pid).items():
        cpu = proc_cpu_s(pid)
        if cpu is not None:
            out.processes[pid] = (cls, cpu)
            out.threads[pid] = threads_cpu_s(pid)
    return out


def wait_for_text(path: Path, text: str, proc: subprocess.Popen, timeout: float) -> bool:
    """Poll a log file (10 ms) until it holds text; False if the process ends first."""
    deadline = time.monotonic() + timeout
    seen = 0
    while time.monotonic() < deadline:
        try:
            with path.open("rb") as fh:
                fh.seek(max(0, seen - len(text)))
                chunk = fh.read()
                if text.encode() in chunk:
                    return True
                seen += len(chunk)
        except OSError:
            pass
        if proc.poll() is not None:
            return False
        time.sleep(0.01)
    return False


# ----------------------------------------------------------------------------- one run
@dataclass
class RunResult:
    config: str
    stats: dict
    cpu_us_per_step: dict[str, float] = field(default_factory=dict)
    threads_us_per_step: dict[str, float] = field(default_factory=dict)  # all processes
    controllers: int = 0
    startup_cpu_s: float = 0.0  # every process's CPU from its start to step 0


def run_config(config: str, args: argparse.Namespace, workdir: Path, rep: int,
               extra: list[str] | None = None) -> RunResult:
    options, previous = CONFIGS.get(config, (extra or [], False))
    options = [o.format(shm_profile=workdir / "fastdds_shm.xml") for o in options]
    tag = f"{config}_{rep}"
    stats_path, log_dir = workdir / f"{tag}.json", workdir / f"{tag}.logs"
    domain = free_domain_id()
    t_end = args.realtime_t_end if config.startswith("realtime") else args.t_end
    cmd = [sys.executable, "-m", "spm_runtime.launcher", "s2_fault_bus1", "--controller", "aec",
           "--t-end", str(t_end), "--stats-json", str(stats_path), "--log-dir", str(log_dir),
           "--domain-id", str(domain), *options]
    if "--no-record" not in options:
        cmd += ["--output", str(workdir / f"{tag}.mcap")]
    env = dict(os.environ)
    prefixes = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([sys.prefix, *prefixes])  # for the previous tree
    if previous:
        if args.previous is None:
            raise SystemExit(f"{config}: needs --previous DIR")
        env["PYTHONPATH"] = str(args.previous)  # and run from there: cwd comes first
    print(f"... {tag}", flush=True)
    with (workdir / f"{tag}.out").open("w") as out:
        proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT,
                                cwd=args.previous if previous else REPO)
        sim_log = log_dir / "simulator.log"
        before = after = None
        if wait_for_text(sim_log, "running", proc, 900):
            before = cpu_snapshot(domain, proc.pid)
            if wait_for_text(sim_log, "done:", proc, 3600):
                after = cpu_snapshot(domain, proc.pid)
        proc.wait(timeout=900)
    if proc.returncode != 0 or not stats_path.exists() or not after:
        tail = (workdir / f"{tag}.out").read_text()[-3000:]
        raise SystemExit(f"{tag} failed (exit {proc.returncode}):\n{tail}")
    stats = json.loads(stats_path.read_text())
    result = RunResult(config, stats)
    result.startup_cpu_s = sum(cpu for _cls, cpu in before.processes.values())
    steps = max(1, int(stats["steps"]))
    totals: dict[str, float] = {}
    for pid, (cls, cpu) in after.processes.items():
        start = before.processes.get(pid, (cls, cpu))[1]  # began in the window: from then
        totals[cls] = totals.get(cls, 0.0) + cpu - start
        result.controllers += cls == "controller"
    for cls, total in totals.items():
        result.cpu_us_per_step[cls] = 1e6 * total / steps
    result.cpu_us_per_step["total"] = sum(v for k, v in result.cpu_us_per_step.items())
    for pid, threads in after.threads.items():
        process = after.processes.get(pid, ("other", 0.0))[0]
        for cls, cpu in threads.items():
            start = before.threads.get(pid, {}).get(cls, cpu)
            for key in (cls, f"{process}/{cls}"):  # all processes; by process class
                result.threads_us_per_step[key] = (result.threads_us_per_step.get(key, 0.0)
                                                   + 1e6 * (cpu - start) / steps)
    return result


def shm_profile(workdir: Path) -> Path:
    """The shipped profile with Fast DDS's shared-memory transport added (for the shm lever)."""
    text = (REPO / "config" / "dds" / "fastdds_localhost.xml").read_text()
    text = text.replace(
        "</transport_descriptors>",
        "  <transport_descriptor>\n        <transport_id>spm_shm</transport_id>\n"
        "        <type>SHM</type>\n      </transport_descriptor>\n    </transport_descriptors>")
    text = text.replace("<transport_id>spm_udp_loopback</transport_id>\n        </userTransports>",
                        "<transport_id>spm_shm</transport_id>\n          "
                        "<transport_id>spm_udp_loopback</transport_id>\n        </userTransports>")
    path = workdir / "fastdds_shm.xml"
    path.write_text(text)
    return path


# ----------------------------------------------------------------------------- report
def median(values: list[float]) -> float:
    values = [v for v in values if v == v]
    return statistics.median(values) if values else float("nan")


def layout_of(config: str) -> str:
    return "composed" if "composed" in config else "processes"


def reference_of(config: str) -> str:
    """The configuration a paired ratio divides by: the project's design of the same layout."""
    return "composed" if layout_of(config) == "composed" else "new"


def report(results: dict[str, list[RunResult]], args: argparse.Namespace) -> str:
    lines = [f"S2, AEC on all {N_MACHINES} machines, {args.t_end:g} s simulated "
             f"(dt_control 10 ms), {args.repeat} interleaved repetitions, medians",
             "CPU µs per step: simulator process (composed: the whole process), all controller "
             "processes per controller-step, recorder process, launcher; total ms per step",
             "x ref: the median over repetitions of the ratio to the reference configuration "
             "of the same repetition (new, or composed): robust to the machine's load drifting",
             f"{'configuration':<22} {'sim':>7} {'ctrl/cs':>8} {'rec':>7} {'launch':>7} "
             f"{'total ms':>8} {'x ref':>6} {'steps/s':>8} {'x ref':>6} {'target':>6} "
             f"{'start s':>7} {'start CPU s':>11} {'missed':>6} {'PSS/ctrl MB':>11}"]
    for config, runs in results.items():
        def cpu(cls: str, per_controller: bool = False, runs: list[RunResult] = runs) -> float:
            vals = []
            for r in runs:
                v = r.cpu_us_per_step.get(cls, 0.0)
                if per_controller:
                    v = v / r.controllers if r.controllers else float("nan")
                vals.append(v)
            return median(vals)

        steps = median([r.stats["steps_per_s"] for r in runs])
        target = TARGETS[layout_of(config)]
        ref = results.get(reference_of(config), [])
        lines.append(
            f"{config:<22} {cpu('simulator'):>7.0f} {cpu('controller', True):>8.0f} "
            f"{cpu('recorder'):>7.0f} {cpu('launcher'):>7.0f} {cpu('total') / 1e3:>8.2f} "
            f"{paired(runs, ref, lambda r: r.cpu_us_per_step['total']):>6.2f} "
            f"{steps:>8.1f} {paired(runs, ref, lambda r: r.stats['steps_per_s']):>6.2f} "
            f"{target:>6.0f} {median([r.stats['startup_s'] for r in runs]):>7.1f}"
            f" {median([r.startup_cpu_s for r in runs]):>11.1f}"
            f" {max(r.stats['missed_deadlines'] or 0 for r in runs):>6}"
            f" {median([r.stats['pss_mb_per_controller_process'] for r in runs]):>11.1f}")
    lines += recording_costs(results)
    lines += ratio_spreads(results)
    classes = ("Python main", "DDS receive", "DDS send", "DDS events", "other threads")
    for title, prefix in (("all processes", ""), ("the simulator process", "simulator/"),
                          ("the controller processes", "controller/")):
        lines += ["", f"the same CPU by thread, {title} (µs per step; threads that ended "
                  "inside the window are not listed)",
                  f"{'configuration':<22} " + " ".join(f"{c:>13}" for c in classes)]
        for config, runs in results.items():
            lines.append(f"{config:<22} " + " ".join(
                f"{median([r.threads_us_per_step.get(prefix + c, 0.0) for r in runs]):>13.0f}"
                for c in classes))
    return "\n".join(lines)


def paired_ratios(runs: list[RunResult], ref: list[RunResult], figure) -> list[float]:
    """figure(run) / figure(reference run of the same repetition), per repetition."""
    return [figure(a) / figure(b) for a, b in zip(runs, ref, strict=False) if figure(b)]


def paired(runs: list[RunResult], ref: list[RunResult], figure) -> float:
    """Median over repetitions of figure(run) / figure(reference run of the same repetition)."""
    return median(paired_ratios(runs, ref, figure))


def ratio_spreads(results: dict[str, list[RunResult]]) -> list[str]:
    """The range of each configuration's paired CPU ratio: a difference smaller than the
    spread is the machine's drift, not the configuration's."""
    out = ["", "paired ratio of the CPU per step to the reference, per repetition (min-max)"]
    for config, runs in results.items():
        reference = reference_of(config)
        if config == reference or reference not in results:
            continue
        ratios = paired_ratios(runs, results[reference], lambda r: r.cpu_us_per_step["total"])
        if ratios:
            out.append(f"{config:<22} x {min(ratios):.2f}-{max(ratios):.2f} against {reference}"
                       f" ({len(ratios)} pairs)")
    return out


def recording_costs(results: dict[str, list[RunResult]]) -> list[str]:
    """Cost of recording: steps/s and CPU per step against the same design without it."""
    out = []
    for base, rec in (("new", "new+rec"), ("new", "new+recorder-process"),
                      ("previous", "previous+rec"), ("composed", "composed+rec"),
                      ("previous-composed", "previous-composed+rec")):
        if base in results and rec in results:
            steps = paired(results[rec], results[base], lambda r: r.stats["steps_per_s"])
            cpu = paired(results[rec], results[base], lambda r: r.cpu_us_per_step["total"])
            out.append(f"recording cost, {rec} against {base} (paired medians): steps/s "
                       f"{100 * (1 - steps):.0f} % lower, CPU per step {100 * (cpu - 1):+.0f} %")
    return out


REALTIME_RUNS = {"realtime": ("54 processes", ["--mode", "realtime"]),
                 "realtime-composed": ("composed", ["--mode", "realtime", "--composed"])}


def realtime_report(label: str, runs: list[RunResult]) -> str:
    lines = [f"realtime mode, {label}, recording in the simulator:"]
    for r in runs:
        s = r.stats
        lines.append(f"  {s['steps']} steps, missed deadlines {s['missed_deadlines']}, "
                     f"real-time factor {s['real_time_factor']:.3f}, {s['message']}; "
                     f"CPU {r.cpu_us_per_step['total'] / 1e3:.2f} ms per step")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--t-end", type=float, default=5.0, help="simulated seconds per run")
    parser.add_argument("--repeat", type=int, default=3, help="interleaved repetitions")
    parser.add_argument("--configs", default=DEFAULT_CONFIGS,
                        help=f"comma-separated, of: {', '.join(CONFIGS)}")
    parser.add_argument("--previous", type=Path, default=None,
                        help="source tree of the previous design (configurations previous*)")
    parser.add_argument("--realtime", action="store_true",
                        help="also the realtime checks (54 processes, and composed; "
                             "--realtime-t-end s each)")
    parser.add_argument("--realtime-t-end", type=float, default=10.0)
    parser.add_argument("--json", type=Path, default=None, help="write every run's figures")
    args = parser.parse_args()
    configs = [c for c in args.configs.split(",") if c]
    unknown = [c for c in configs if c not in CONFIGS]
    if unknown:
        parser.error(f"unknown configurations {unknown}")
    if any(CONFIGS[c][1] for c in configs) and args.previous is None:
        configs = [c for c in configs if not CONFIGS[c][1]]
        print("(no --previous DIR: the previous design's configurations are left out)")
    results: dict[str, list[RunResult]] = {c: [] for c in configs}
    realtime: dict[str, list[RunResult]] = {name: [] for name in REALTIME_RUNS}
    with tempfile.TemporaryDirectory(prefix="bench_runtime_") as tmp:
        workdir = Path(tmp)
        shm_profile(workdir)
        for rep in range(args.repeat):
            order = configs[rep % len(configs):] + configs[:rep % len(configs)]
            for config in order:
                results[config].append(run_config(config, args, workdir, rep))
        if args.realtime:
            for name, (_, options) in REALTIME_RUNS.items():
                realtime[name].append(run_config(name, args, workdir, 0, options))
    print()
    print(report(results, args))
    for name, runs in realtime.items():
        if runs:
            print(realtime_report(REALTIME_RUNS[name][0], runs))
    if args.json:
        args.json.write_text(json.dumps(
            {c: [{"stats": r.stats, "cpu_us_per_step": r.cpu_us_per_step,
                  "threads_us_per_step": r.threads_us_per_step,
                  "controllers": r.controllers} for r in runs]
             for c, runs in {**results, **realtime}.items()}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
