"""The launcher's child processes: started in their own process groups with logs to files,
forked from the controller fork server (spm_runtime.zygote) or started as commands, watched
and ended by pid (SIGINT for an orderly stop, SIGKILL after a grace period)."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import select
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from spm_runtime.exit_codes import EXIT_HANDSHAKE

LOG = logging.getLogger("spm_aec.launch")
DISCOVERY_PROCESS = "discovery"  # the discovery server's process name (and log file)
STOP_GRACE_S = 20.0  # 54 processes shutting down at once on 2 cores
RESPAWN_MAX = 5  # restarts of one controller in a run (--respawn), then it stays down


class ForkedProcess:
    """A controller process forked by the zygote (spm_runtime.zygote), watched by pid.

    Not the launcher's child, so it cannot be waited for: it is watched through a pidfd
    (pidfd_open(2), Linux 5.3: readable once the process has terminated, and never another
    process that got its pid), else by its /proc entry. The launcher looks at its 54 children
    five times a second; reading /proc/PID/stat each time was two thirds of the launcher's CPU
    in a profile of a 54-process run."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None
        self._pidfd: int | None = None
        try:
            self._pidfd = os.pidfd_open(pid)
        except ProcessLookupError:  # already gone
            self.returncode = -1
        except (AttributeError, OSError):  # no pidfd here: the /proc entry
            pass

    def poll(self) -> int | None:
        if self.returncode is None and self._terminated():
            self.returncode = -1  # the zygote reaps it; its exit code is in its log
            if self._pidfd is not None:
                os.close(self._pidfd)
                self._pidfd = None
        return self.returncode

    def _terminated(self) -> bool:
        if self._pidfd is not None:
            return bool(select.select([self._pidfd], [], [], 0)[0])
        try:
            state = Path(f"/proc/{self.pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            return True
        return state in ("Z", "X")

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0)
            time.sleep(0.05)
        return self.returncode or 0


class ProcessSet:
    """Child processes, each in its own process group, logs to files; ended by pid."""

    def __init__(self, env: dict[str, str], log_dir: Path) -> None:
        self.env = env
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen | ForkedProcess] = {}
        self.commands: dict[str, list[str]] = {}  # how each was started (respawn)
        self.forked_args: dict[str, list[str]] = {}
        self.zygote: subprocess.Popen | None = None
        self.memory_mb: dict[str, float] = {}  # PSS sampled once the run is going
        log_dir.mkdir(parents=True, exist_ok=True)

    def log_path(self, name: str, attempt: int = 0) -> Path:
        """A child's log file; a respawned one's (attempt n) its own, next to the first."""
        return self.log_dir / (f"{name}.log" if attempt == 0 else f"{name}.respawn{attempt}.log")

    def start(self, name: str, cmd: list[str], attempt: int = 0,
              env: dict[str, str] | None = None) -> subprocess.Popen:
        """env: this child's own environment instead of the set's."""
        self.commands[name] = cmd
        log = self.log_path(name, attempt).open("w")
        proc = subprocess.Popen(cmd, env=env or self.env, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        log.close()
        self.procs[name] = proc
        return proc

    def start_forked(self, jobs: list[tuple[str, list[str]]]) -> None:
        """Start controller processes through one fork server (see spm_runtime.zygote); it
        stays ready for respawns until close_zygote."""
        self.zygote = subprocess.Popen(
            [sys.executable, "-m", "spm_runtime.zygote"], env=self.env, text=True,
            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=(self.log_dir / "zygote.log").open("w"), start_new_session=True)
        for name, args in jobs:
            self._fork(name, args)

    def _fork(self, name: str, args: list[str], attempt: int = 0) -> None:
        self.forked_args[name] = args
        job = {"name": name, "args": args, "log": str(self.log_path(name, attempt))}
        self.zygote.stdin.write(json.dumps(job) + "\n")
        self.zygote.stdin.flush()
        answer = json.loads(self.zygote.stdout.readline())
        self.procs[name] = ForkedProcess(int(answer["pid"]))

    def respawn(self, name: str, attempt: int) -> None:
        """Start a dead child again, as it was started (forked or by its command)."""
        if name in self.forked_args:
            self._fork(name, self.forked_args[name], attempt)
        else:
            self.start(name, self.commands[name], attempt)

    def close_zygote(self) -> None:
        if self.zygote is not None and not self.zygote.stdin.closed:
            self.zygote.stdin.close()  # the server reaps its children, then exits
        if self.zygote is not None:
            try:
                self.zygote.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                os.killpg(self.zygote.pid, signal.SIGKILL)
                self.zygote.wait()

    def running(self, prefix: str = "") -> list[str]:
        return [n for n, p in self.procs.items() if n.startswith(prefix) and p.poll() is None]

    def stop(self, names: list[str], grace: float = STOP_GRACE_S) -> None:
        """SIGINT (orderly shutdown), then SIGKILL after the grace period."""
        for name in names:
            self._signal(name, signal.SIGINT)
        deadline = time.monotonic() + grace
        for name in names:
            proc = self.procs[name]
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                LOG.warning("%s did not stop in %.0f s: killing it", name, grace)
                self._signal(name, signal.SIGKILL)
                proc.wait()

    def _signal(self, name: str, sig: int) -> None:
        proc = self.procs[name]
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, sig)


def pss_mb(pid: int) -> float:
    """Proportional set size of a process (shared pages split among their users), MB."""
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def exit_status(code: int) -> int:
    """A child's return code as the launcher's exit status: killed by signal N -> 128 + N (as
    a shell reports it), not a negative number the OS would truncate."""
    return 128 - code if code < 0 else code


@dataclass
class ChildDeaths:
    """Children other than the simulator that ended while the run went on, by name; with
    respawn, a controller that dies during the run is started again (as launch_ros's
    respawn does), up to RESPAWN_MAX times."""

    respawn: bool = False
    names: dict[str, int | None] = field(default_factory=dict)  # name -> exit code (down)
    respawned: dict[str, int] = field(default_factory=dict)  # name -> restarts so far

    def check(self, procs: ProcessSet, started: bool) -> int | None:
        """Note every newly dead controller or recorder (logged by name); EXIT_HANDSHAKE when
        a controller died before the run started (the handshake can never complete)."""
        for name, proc in list(procs.procs.items()):
            if name == "simulator" or name in self.names or proc.poll() is None:
                continue
            attempt = self.respawned.get(name, 0)
            log = procs.log_path(name, attempt)
            if name.startswith("controller") and not started:
                self.names[name] = proc.returncode
                LOG.error("%s exited (code %s) before the run started; stopping (see %s)",
                          name, proc.returncode, log)
                return EXIT_HANDSHAKE
            if self.respawn and name.startswith("controller") and attempt < RESPAWN_MAX:
                self.respawned[name] = attempt + 1
                procs.respawn(name, attempt + 1)
                LOG.warning("%s exited (code %s) during the run (see %s): respawned", name,
                            proc.returncode, log)
                continue
            self.names[name] = proc.returncode
            what = {"recorder": "the recording is incomplete",
                    DISCOVERY_PROCESS: "participants that join now are not discovered"}.get(
                name, "its input is held")
            LOG.error("%s exited (code %s) during the run: %s (see %s)", name,
                      proc.returncode, what, log)
        return None

    def summary(self) -> str | None:
        notes = []
        if self.respawned:
            notes.append("respawned: " + ", ".join(
                f"{name} ({n}x)" for name, n in sorted(self.respawned.items())))
        if self.names:
            notes.append("exited during the run: " + ", ".join(
                f"{name} (code {code})" for name, code in sorted(self.names.items())))
        return "; ".join(notes) or None
