#!/usr/bin/env python3
"""Benchmark of the live view (`spm_aec run --live`): lockstep steps/s with and without it.

Runs scenario S2 (AEC on all 54 machines, composed by default: the run whose simulator does
the most per second, so any cost of the live feed shows most) through the real launcher in
four configurations, interleaved (each repetition runs every one once, in a rotated order,
so that other load on the machine hits them alike), and prints per configuration the median
of the simulator process's CPU per step (utime + stime of all its threads, the live feed's
and the SDK's server's among them, between its "running" and "done" log lines:
scripts/bench_runtime.py's account, robust to other load on the machine, so the primary
figure), of the run's steps/s, and of each one's ratio to the run without --live of the same
repetition:

- ``no-live``: the run as it is without the flag (recorded in-process), the peer;
- ``live, no client``: the server up, nobody connected;
- ``live, layout client``: a client of the protocol (test/foxglove_client.py) subscribed to
  what config/foxglove/layout.json shows (/grid/snapshot, /grid/events, /grid/status),
  reading everything, as the Foxglove app with that layout would;
- ``live, all-topics client``: subscribed to every topic (116 messages a step), reading
  everything as fast as it can: the client itself, in Python, takes most of a core of the
  machine's two, so this one measures the run beside a busy client as much as the feed;
- ``live, slow client``: subscribed to every topic, reading nothing (its socket and the
  server's outbox fill; the run must not slow down).

Also the live feed's own account from the simulator's log: messages forwarded and dropped.

Whole runs move by tens of percent with other load on the machine, more than any cost of the
feed, so a second part measures the one place the run touches the feed, in one process: the
recording's write path (McapRunWriter.write_all of a step's 116 messages in batches of 1044,
as the simulator writes them), without a feed, with one and no client, with a client of the
layout's topics and with one of every topic (each client a process of its own, reading),
interleaved ``--writer-repeat`` times; the time per step is the calling thread's wall time,
the GIL handed to the forwarder included.

    .venv/bin/python scripts/bench_live.py [--t-end 5] [--repeat 3] [--processes]
        [--writer-repeat 7] [--writer-only]
"""

from __future__ import annotations

import argparse
import json
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "test"))  # the protocol client lives with the tests

from bench_runtime import (  # noqa: E402  (scripts/)
    cpu_snapshot,
    threads_cpu_s,
    wait_for_text,
)
from foxglove_client import FoxgloveClient  # noqa: E402

from spm_runtime.dds import free_domain_id  # noqa: E402
from spm_runtime.live import LiveAddress, LiveFeed  # noqa: E402
from spm_runtime.mcap_format import McapRunWriter  # noqa: E402
from spm_sim import interface  # noqa: E402

CONFIGS = ("no-live", "live, no client", "live, layout client", "live, all-topics client",
           "live, slow client")
LAYOUT_TOPICS = [interface.SNAPSHOT, interface.EVENTS, interface.STATUS]
FEED_RE = re.compile(r"live at \S+: (\d+) client\(s\), (\d+) messages forwarded, (\d+) dropped")


# the simulator's threads by what they do: the lockstep's (the main thread), the SDK's server
# (tokio's workers), the rest (DDS's, the live feed's forwarder: Python 3.11 gives a thread's
# name to the OS only for the main one)
THREADS = (("tokio", "server"),)


def simulator_thread_class(pid: int, tid: int, comm: str) -> str:
    """main, one of THREADS' classes, or other."""
    if tid == pid:
        return "main"
    return next((label for prefix, label in THREADS if comm.startswith(prefix)), "other")


def simulator_threads_s(pid: int) -> dict[str, float]:
    """CPU s of the simulator process's live threads, by THREADS class (main, other)."""
    return threads_cpu_s(pid, simulator_thread_class)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class Client(threading.Thread):
    """Subscribes to the layout's topics or every topic of the run; reads everything (or
    nothing: slow)."""

    def __init__(self, url: str, run: subprocess.Popen, slow: bool, every_topic: bool) -> None:
        super().__init__(daemon=True)
        self.url, self.proc, self.slow, self.every_topic = url, run, slow, every_topic
        self.received = 0
        self.error = ""

    def run(self) -> None:
        client = None
        try:
            while client is None:
                try:
                    client = FoxgloveClient(self.url, keepalive=not self.slow).open()
                except OSError:
                    if self.proc.poll() is not None:
                        return
                    time.sleep(0.1)
            client.wait_for_channels([interface.SNAPSHOT, interface.STATUS])
            client.subscribe(sorted(client.channels) if self.every_topic else
                             [t for t in LAYOUT_TOPICS if t in client.channels])
            while self.proc.poll() is None:
                if self.slow:
                    time.sleep(0.1)
                elif client.receive(1.0) is not None:
                    self.received += 1
        except (OSError, TimeoutError) as exc:
            self.error = str(exc)
        finally:
            if client is not None:
                client.close()


def simulator_pid(snapshot) -> int:
    return next(pid for pid, (cls, _) in snapshot.processes.items() if cls == "simulator")


def run_once(config: str, args: argparse.Namespace, workdir: Path) -> dict:
    port = free_port()
    out = workdir / f"{config.replace(' ', '').replace(',', '_')}_{time.monotonic_ns()}.mcap"
    stats = out.with_suffix(".json")
    domain = free_domain_id()
    cmd = [sys.executable, "-m", "spm_runtime.launcher", "s2_fault_bus1", "--t-end",
           str(args.t_end), "--output", str(out), "--stats-json", str(stats), "--domain-id",
           str(domain)]
    cmd += [] if args.processes else ["--composed"]
    if config != "no-live":
        cmd += ["--live", str(port)]
    run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           start_new_session=True)
    client = None
    if config.endswith("client") and config != "live, no client":
        client = Client(LiveAddress("127.0.0.1", port).url, run, slow="slow" in config,
                        every_topic="layout" not in config)
        client.start()
    sim_log = out.with_suffix(".logs") / "simulator.log"
    before = after = None
    threads: list[dict[str, float]] = []
    if wait_for_text(sim_log, "running", run, 900):
        before = cpu_snapshot(domain, run.pid)
        threads.append(simulator_threads_s(simulator_pid(before)))
        if wait_for_text(sim_log, "done:", run, 1800):
            after = cpu_snapshot(domain, run.pid)
            threads.append(simulator_threads_s(simulator_pid(after)))
    stdout, stderr = run.communicate(timeout=1800)
    if client is not None:
        client.join(10)
    if run.returncode != 0:
        raise SystemExit(f"{config}: exit {run.returncode}\n{stdout}\n{stderr[-2000:]}")
    result = json.loads(stats.read_text())
    if before is None or after is None:
        raise SystemExit(f"{config}: the simulator's log has no running/done lines")
    sim_cpu = sum(after.processes[pid][1] - before.processes.get(pid, (c, cpu))[1]
                  for pid, (c, cpu) in after.processes.items() if c == "simulator")
    steps = max(1, int(result["steps"]))
    result["sim_cpu_ms_per_step"] = 1e3 * sim_cpu / steps
    for cls in ("main", "server", "other"):
        result[f"{cls}_ms_per_step"] = 1e3 * (threads[1].get(cls, 0.0)
                                              - threads[0].get(cls, 0.0)) / steps
    feed = FEED_RE.search((out.with_suffix(".logs") / "simulator.log").read_text())
    result["forwarded"] = int(feed[2]) if feed else 0
    result["dropped"] = int(feed[3]) if feed else 0
    result["received"] = client.received if client else 0
    for path in (out, stats):
        path.unlink(missing_ok=True)
    return result


WRITER_CONFIGS = ("no feed", "feed, no client", "feed, layout client", "feed, all-topics client")
CLIENT_CODE = """
import sys
sys.path.insert(0, {test!r})
from foxglove_client import FoxgloveClient
client = FoxgloveClient({url!r}).open()
client.wait_for_channels({wanted!r})
client.subscribe({wanted!r} if {layout!r} else sorted(client.channels))
print("subscribed", flush=True)
while client.receive(3) is not None:
    pass
"""


def writer_step_us(config: str, workdir: Path, batches: int = 60) -> float:
    """Wall µs per lockstep step (116 messages) of the recording's write path."""
    topics = [spec for spec in interface.run_topics(54)][:116]
    feed = None if config == "no feed" else LiveFeed(LiveAddress("127.0.0.1", free_port()))
    writer = McapRunWriter(workdir / "writer.mcap", {"scenario_name": "bench"}, feed)
    channels = [writer.add_channel(t.topic, t.type_name) for t in topics]
    client = None
    if config.endswith("client") and config != "feed, no client":
        wanted = LAYOUT_TOPICS
        client = subprocess.Popen([sys.executable, "-c", CLIENT_CODE.format(
            test=str(REPO / "test"), url=feed.address.url, wanted=wanted,
            layout="layout" in config)], stdout=subprocess.PIPE, text=True)
        client.stdout.readline()
        while not feed.active:
            time.sleep(0.01)
    per_batch = 1044  # 9 steps of 116 messages
    chans = [channels[k % len(channels)] for k in range(per_batch)]
    data = [bytes(200)] * per_batch
    t0 = time.perf_counter()
    for b in range(batches):
        writer.write_all(chans, data, [b * per_batch + k for k in range(per_batch)])
        time.sleep(0.005)  # the steps between two batches, the GIL free (waits of a step)
    elapsed = time.perf_counter() - t0 - batches * 0.005
    writer.close()
    if client is not None:
        client.kill()
        client.wait()
    return 1e6 * elapsed / (batches * 9)


def writer_part(repeat: int) -> None:
    times: dict[str, list[float]] = {c: [] for c in WRITER_CONFIGS}
    with tempfile.TemporaryDirectory(prefix="bench_live_writer_") as tmp:
        for rep in range(repeat):
            order = WRITER_CONFIGS[rep % 4:] + WRITER_CONFIGS[:rep % 4]
            for c in order:
                times[c].append(writer_step_us(c, Path(tmp)))
    print(f"\nthe recording's write path, µs per step (116 messages), median of {repeat} "
          "interleaved repetitions (sleeps between batches excluded)")
    print(f"{'configuration':<26} {'µs/step':>8} {'vs no feed':>10}")
    base = statistics.median(times["no feed"])
    for c in WRITER_CONFIGS:
        med = statistics.median(times[c])
        print(f"{c:<26} {med:>8.1f} {med - base:>+10.1f}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--t-end", type=float, default=5.0, help="simulated s per run")
    parser.add_argument("--repeat", type=int, default=3, help="interleaved repetitions")
    parser.add_argument("--processes", action="store_true",
                        help="54 controller processes instead of the composed process")
    parser.add_argument("--writer-repeat", type=int, default=7,
                        help="interleaved repetitions of the write-path part")
    parser.add_argument("--writer-only", action="store_true", help="the write-path part only")
    args = parser.parse_args()
    if args.writer_only:
        writer_part(args.writer_repeat)
        return 0
    results: dict[str, list[dict]] = {c: [] for c in CONFIGS}
    ratios: dict[str, list[float]] = {c: [] for c in CONFIGS}
    cpu_ratios: dict[str, list[float]] = {c: [] for c in CONFIGS}
    with tempfile.TemporaryDirectory(prefix="bench_live_") as tmp:
        for rep in range(args.repeat):
            order = CONFIGS[rep % len(CONFIGS):] + CONFIGS[:rep % len(CONFIGS)]
            this = {c: run_once(c, args, Path(tmp)) for c in order}
            for c in CONFIGS:
                results[c].append(this[c])
                ratios[c].append(this[c]["steps_per_s"] / this["no-live"]["steps_per_s"])
                cpu_ratios[c].append(this[c]["sim_cpu_ms_per_step"]
                                     / this["no-live"]["sim_cpu_ms_per_step"])
            print(f"repetition {rep + 1}/{args.repeat}: " + ", ".join(
                f"{c} {this[c]['steps_per_s']:.0f} steps/s "
                f"{this[c]['sim_cpu_ms_per_step']:.2f} ms" for c in CONFIGS), flush=True)
    layout = "54 controller processes" if args.processes else "composed"
    print(f"\nS2, AEC on 54 machines, {layout}, {args.t_end:g} s simulated, median of "
          f"{args.repeat} interleaved repetitions")
    print("CPU per step of the simulator process, ms: all its threads (ratio to no-live), its "
          "main thread (the lockstep's), the SDK's server threads, the others (DDS, the "
          "forwarder)")
    print(f"{'configuration':<24} {'CPU':>6} {'ratio':>6} {'main':>6} {'server':>6} {'other':>6} "
          f"{'steps/s':>8} {'ratio':>6} {'forwarded':>10} {'dropped':>8} {'client got':>10} "
          f"{'missed':>6}")
    for c in CONFIGS:
        rs = results[c]
        print(f"{c:<24} {statistics.median(r['sim_cpu_ms_per_step'] for r in rs):>6.2f} "
              f"{statistics.median(cpu_ratios[c]):>6.2f} "
              f"{statistics.median(r['main_ms_per_step'] for r in rs):>6.2f} "
              f"{statistics.median(r['server_ms_per_step'] for r in rs):>6.3f} "
              f"{statistics.median(r['other_ms_per_step'] for r in rs):>6.3f} "
              f"{statistics.median(r['steps_per_s'] for r in rs):>8.0f} "
              f"{statistics.median(ratios[c]):>6.2f} "
              f"{statistics.median(r['forwarded'] for r in rs):>10.0f} "
              f"{statistics.median(r['dropped'] for r in rs):>8.0f} "
              f"{statistics.median(r['received'] for r in rs):>10.0f} "
              f"{max(r['missed_deadlines'] or 0 for r in rs):>6}")
    writer_part(args.writer_repeat)
    return 0


if __name__ == "__main__":
    sys.exit(main())
