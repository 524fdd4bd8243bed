"""Where a launched run's CPU goes, by CPU time: each process kind's share of the samples,
and within it each library's (the Python interpreter, Fast DDS, the kernel, ...).

Wall-clock samplers (py-spy) count a process that is descheduled inside a system call where
it waits: a controller whose command wakes the simulator shows up in ``sendmsg``, one waiting
for its sample in ``rcl_wait``. perf's ``cpu-clock`` event (a software clock, which works in
virtual machines without hardware counters) samples only what runs. This starts a run
(``spm_aec run``, 54 controller processes unless told otherwise), waits until it steps,
records every CPU for ``--seconds`` with perf, stops the run (SIGINT: the orderly stop) and
prints the shares (docs/design.md, "Where the CPU of a step goes"). The run is not
recorded (--no-record).

    .venv/bin/python scripts/profile_cpu.py [--seconds 5] [-- other spm_aec run options]
    .venv/bin/python scripts/profile_cpu.py -- --composed

Needs perf (Debian: linux-perf) and leave to sample the whole system (root, or
kernel.perf_event_paranoid at most 0).
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

from bench_runtime import run_processes, thread_class  # the same classes as its CPU account

from spm_runtime.dds import free_domain_id

REPO = Path(__file__).resolve().parents[1]
PROGRESS = re.compile(r"\s*step (\d+)\b")
SAMPLE = re.compile(  # perf script -F comm,pid,tid,ip,dso
    r"^\s*(?P<comm>.+?)\s+(?P<pid>\d+)/(?P<tid>\d+)\s+[0-9a-f]+\s+\((?P<dso>.*)\)\s*$")
START_STEP = 100  # past the handshake and step 0's re-sends


def library(dso: str) -> str:
    """A short name: kernel, python3.11 (the interpreter, statically linked) or libpython3.11
    (shared), libfastdds, _rclpy_pybind11, ..."""
    if dso == "[kernel.kallsyms]":
        return "kernel"
    name = Path(dso).name or dso
    return re.sub(r"(\.cpython-\d+.*|\.so[.\d]*$)", "", name) or "?"


def wait_for_steps(proc: subprocess.Popen, started: threading.Event) -> None:
    """Drain the launcher's output; set started once it has stepped START_STEP steps."""
    assert proc.stdout is not None
    for line in proc.stdout:
        match = PROGRESS.match(line)
        if match and int(match.group(1)) >= START_STEP:
            started.set()
    started.set()  # ended (or failed) before: the caller checks the return code


def record(seconds: float, out: Path) -> None:
    subprocess.run(["perf", "record", "-q", "-e", "cpu-clock", "-F", "999", "-a", "-o",
                    str(out), "--", "sleep", str(seconds)], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def shares(data: Path, roles: dict[int, str]) -> tuple[int, dict[str, collections.Counter]]:
    """Samples per (role, thread kind) and per library within each."""
    by: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    total = 0
    script = subprocess.run(["perf", "script", "-i", str(data), "-F", "comm,pid,tid,ip,dso"],
                            check=True, capture_output=True, text=True).stdout
    for line in script.splitlines():
        match = SAMPLE.match(line)
        if not match:
            continue
        total += 1
        pid, tid = int(match["pid"]), int(match["tid"])
        if pid == 0:
            key = "idle"
        elif pid in roles:
            key = f"{roles[pid]}, {thread_class(pid, tid, match['comm'])}"
        else:
            key = "other work on the machine"
        by[key][library(match["dso"])] += 1
    return total, by


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="perf's recording, s")
    parser.add_argument("--t-end", type=float, default=60.0,
                        help="simulated seconds the run is started with (it is stopped after "
                             "the recording)")
    parser.add_argument("run_args", nargs="*", help="after --: more spm_aec run options")
    args = parser.parse_args()
    if shutil.which("perf") is None:
        sys.exit("perf not found (Debian: apt-get install linux-perf)")
    domain = free_domain_id()
    run = [str(REPO / ".venv" / "bin" / "spm_aec"), "run", "--no-record", "--t-end",
           str(args.t_end), "--domain-id", str(domain), *args.run_args]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(run, cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    started = threading.Event()
    reader = threading.Thread(target=wait_for_steps, args=(proc, started), daemon=True)
    reader.start()
    try:
        started.wait()
        if proc.poll() is not None:
            sys.exit(f"the run ended before step {START_STEP} (exit code {proc.returncode})")
        roles = run_processes(domain, proc.pid)
        with tempfile.TemporaryDirectory() as tmp:
            data = Path(tmp) / "perf.data"
            print(f"recording {args.seconds:g} s of every CPU ({len(roles)} processes in the "
                  f"run) ...", flush=True)
            record(args.seconds, data)
            if proc.poll() is not None:
                print("the run ended during the recording: the shares include idle time "
                      "after it (raise --t-end)", file=sys.stderr)
            total, by = shares(data, roles)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
    counts = collections.Counter({role: sum(c.values()) for role, c in by.items()})
    n_controllers = sum(1 for r in roles.values() if r == "controller")
    print(f"{total} samples of cpu-clock at 999 Hz over {args.seconds:g} s, all CPUs "
          f"({n_controllers} controller processes)")
    for role, n in counts.most_common():
        libs = ", ".join(f"{lib} {k / n * 100:.0f} %" for lib, k in by[role].most_common(6)
                         if k / n >= 0.01)
        print(f"  {role:32s} {n / total * 100:5.1f} %   {libs}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
