#!/usr/bin/env python3
"""Where a launched run's step goes, phase by phase: thread CPU and wall time per step.

Runs ``spm_aec run`` with ``scripts/phase_account_hook`` first on the run's PYTHONPATH: its
``sitecustomize`` wraps the simulator's phases (publishing the samples, collecting the
commands, the DAE advance, snapshot, status, ...) and each controller's (decode, update,
command bytes, publish, status; the wait-set loop's pass with ``-- --controller-loop
waitset``) and has every process print its totals
to its log; this script reads the logs after the run and prints, per phase, µs of thread CPU
and of wall time per step (controllers: the mean over them). A phase's wall time beyond its
CPU is time its thread waited: for a message, or for a core (56 processes on 2).

The wrappers cost a Python frame and two clock readings per call (the "timer" row, CPU per
step): the run is a little slower than without them. bench_runtime.py gives the unwrapped
run's CPU per process and steps/s.

    .venv/bin/python scripts/phase_account.py [--t-end 20] [--record] [-- spm_aec run options]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from spm_runtime.dds import free_domain_id

REPO = Path(__file__).resolve().parents[1]
HOOK = Path(__file__).resolve().parent / "phase_account_hook"
LOGS = re.compile(r"^logs: (.+)$", re.M)
MARK = "PHASE-ACCOUNT "


def last_account(log: Path) -> dict | None:
    """The last account a process printed to its log (None: it printed none)."""
    found = None
    with open(log, errors="replace") as fh:
        for line in fh:
            if line.startswith(MARK):
                found = line
    return json.loads(found[len(MARK):]) if found else None


def per_step(account: dict) -> dict[str, tuple[float, float]]:
    """phase -> (µs of CPU, µs of wall) per step of that process."""
    steps = account["steps"]
    return {phase: (cpu / steps / 1e3, wall / steps / 1e3)
            for phase, (cpu, wall, _calls) in account["phases"].items()}


def print_table(rows: dict[str, list[tuple[float, float]]]) -> None:
    for phase, values in rows.items():
        cpu = statistics.fmean(v[0] for v in values)
        wall = statistics.fmean(v[1] for v in values)
        wall_text = "" if phase == "timer" else f"{wall:10.1f}"
        print(f"  {phase:42s}{cpu:10.1f}{wall_text}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--t-end", type=float, default=20.0, help="simulated seconds")
    parser.add_argument("--record", action="store_true",
                        help="the simulator records the run (to a temporary file): its "
                             "recording's calls are phases too")
    parser.add_argument("run_args", nargs="*", help="after --: more spm_aec run options")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        recording = ["--output", str(Path(tmp) / "run.mcap")] if args.record else ["--no-record"]
        return account(args, recording)


def account(args: argparse.Namespace, recording: list[str]) -> int:
    run = [str(REPO / ".venv" / "bin" / "spm_aec"), "run", *recording, "--t-end",
           str(args.t_end), "--domain-id", str(free_domain_id()), *args.run_args]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(HOOK), *filter(None, [os.environ.get("PYTHONPATH")])]))
    print("running:", " ".join(run[1:]), flush=True)
    done = subprocess.run(run, cwd=REPO, env=env, capture_output=True, text=True)
    for line in done.stdout.splitlines():
        if line.startswith(("steps ", "start-up")):
            print(line)
    logs = LOGS.search(done.stdout)
    if done.returncode != 0 or logs is None:
        sys.stdout.write(done.stdout[-2000:] + done.stderr[-2000:])
        sys.exit(f"the run failed (exit code {done.returncode})")
    log_dir = (REPO / logs.group(1).strip()).resolve()
    simulator: dict[str, list[tuple[float, float]]] = {}
    controllers: dict[str, list[tuple[float, float]]] = {}
    for log in sorted(log_dir.glob("*.log")):
        account = last_account(log)
        if account is None:
            continue
        for phase, value in per_step(account).items():
            table = simulator if phase.startswith("simulator") else controllers
            if phase == "timer":
                table = simulator if log.name.startswith("simulator") else controllers
            table.setdefault(phase, []).append(value)
    if not simulator and not controllers:
        sys.exit(f"no account in {log_dir} (was the hook imported?)")
    n = len(controllers.get("controller: on_bytes (all below)", []))
    print(f"{'µs per step':44}{'CPU':>10}{'wall':>10}")
    print("simulator")
    print_table(simulator)
    print(f"each controller (the mean of {n})")
    print_table(controllers)
    return 0


if __name__ == "__main__":
    sys.exit(main())
