"""Where a screen's tasks run: in this process, or on Dask distributed.

    run_tasks(tasks, store)                              # a LocalCluster sized to the machine
    run_tasks(tasks, store, workers=4)                   # ... of 4 worker processes
    run_tasks(tasks, store, scheduler="tcp://host:8786") # an existing cluster
    run_tasks(tasks, store, workers=0)                   # serially here, no Dask

Dask distributed is the engine (docs/screening.md, "Engine"): one task per contingency and
controller (its CCT bisection inside it, a few seconds of CPU, so the scheduler's overhead of
about a millisecond a task is far below 2 %), results gathered as they finish and written to
the store (spm_analysis.screen_store) by this process only. A worker that dies has its tasks
run again elsewhere (the scheduler's own rule: a task is given up after
`distributed.scheduler.allowed-failures` deaths, 3 by default); a task that raises is tried
RETRIES more times. A task already stored is not submitted: a rerun computes what is missing.

A LocalCluster listens on loopback only. Against an existing cluster every worker must run
the same code: each worker's code digest is compared with this process's first, and a
mismatch stops the screen before any task is sent.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from distributed import Client, LocalCluster, as_completed

from spm_analysis.screen_store import ResultStore
from spm_analysis.screen_task import ScreenTask, code_digest, screen_contingency

LOG = logging.getLogger("spm_aec.screen")

RETRIES = 2
PROGRESS_SECONDS = 10.0


class EngineError(RuntimeError):
    """The cluster cannot run this screen (unreachable, no workers, other code)."""


@dataclass
class EngineReport:
    submitted: int = 0
    skipped: int = 0  # already stored
    stored: int = 0
    errors: int = 0
    wall_s: float = 0.0
    task_cpu_s: float = 0.0  # the tasks' own CPU, summed
    workers: int = 0
    engine: str = ""


class Progress:
    """A line every PROGRESS_SECONDS (and at the end): done/total, rate, ETA."""

    def __init__(self, total: int, label: str) -> None:
        self.total, self.label, self.done = total, label, 0
        self.t0 = self.last = time.monotonic()

    def step(self, row: dict) -> None:
        self.done += 1
        now = time.monotonic()
        if now - self.last >= PROGRESS_SECONDS or self.done == self.total:
            self.last = now
            rate = self.done / max(now - self.t0, 1e-9)
            eta = (self.total - self.done) / rate if rate > 0 else float("inf")
            LOG.info("%s %d/%d (%.0f %%), %.2f tasks/s, ETA %s; last %s %s", self.label,
                     self.done, self.total, 100.0 * self.done / self.total, rate,
                     _duration(eta), row["contingency"], row["controller"])


def _duration(s: float) -> str:
    if s == float("inf"):
        return "?"
    m, sec = divmod(round(s), 60)
    return f"{m} min {sec:02d} s" if m else f"{sec} s"


def default_workers() -> int:
    """One worker process per core this process may use."""
    return max(1, len(os.sched_getaffinity(0)))


def run_tasks(tasks: Sequence[ScreenTask], store: ResultStore, workers: int | None = None,
              scheduler: str | None = None,
              on_result: Callable[[dict], None] | None = None) -> EngineReport:
    """Run the tasks not yet in the store and store each result as it arrives."""
    t0 = time.perf_counter()
    todo, seen = [], set()
    for task in tasks:
        key = task.key
        if key not in store.done and key not in seen:
            todo.append(task)
            seen.add(key)
    report = EngineReport(submitted=len(todo), skipped=len(tasks) - len(todo))
    if report.skipped:
        LOG.info("%d of %d tasks already stored in %s", report.skipped, len(tasks),
                 store.directory)
    progress = Progress(len(todo), "screen")

    def take(row: dict) -> None:
        if store.add(row):
            report.stored += 1
            report.errors += bool(row["error"])
            report.task_cpu_s += row["cpu_s"]
        if row["error"]:
            LOG.warning("%s %s: %s", row["contingency"], row["controller"], row["error"])
        progress.step(row)
        if on_result is not None:
            on_result(row)

    try:
        if not todo:
            pass
        elif workers == 0 and scheduler is None:
            report.engine, report.workers = "serial", 1
            for task in todo:
                take(screen_contingency(task))
        else:
            _run_on_dask(todo, take, report, workers, scheduler)
    finally:
        store.flush()
    report.wall_s = time.perf_counter() - t0
    return report


def _run_on_dask(todo: list[ScreenTask], take: Callable[[dict], None], report: EngineReport,
                 workers: int | None, scheduler: str | None) -> None:
    cluster = None
    if scheduler is None:
        n = workers or default_workers()
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address="127.0.0.1:0",
                               silence_logs=logging.WARNING)
        report.engine = f"LocalCluster({n} workers)"
    try:
        client = Client(cluster if cluster is not None else scheduler, timeout="30s")
    except (OSError, TimeoutError) as exc:
        if cluster is not None:
            cluster.close()
        raise EngineError(f"cannot reach the Dask scheduler {scheduler}: {exc}") from exc
    try:
        if scheduler is not None:
            report.engine = f"scheduler {scheduler}"
            _check_workers(client, scheduler)
        report.workers = len(client.scheduler_info()["workers"])
        futures = [client.submit(screen_contingency, task, key=f"screen-{task.key}",
                                 retries=RETRIES, pure=False) for task in todo]
        for future in as_completed(futures):
            row = future.result()
            future.release()
            take(row)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _check_workers(client: Client, scheduler: str, wait_s: float = 30.0) -> None:
    """At least one worker, every worker on this code (its digest)."""
    deadline = time.monotonic() + wait_s
    while not client.scheduler_info()["workers"]:
        if time.monotonic() > deadline:
            raise EngineError(f"the Dask scheduler {scheduler} has no workers after "
                              f"{wait_s:g} s (start them with `dask worker {scheduler}`)")
        time.sleep(0.5)
    mine = code_digest()
    other = {w: d for w, d in client.run(code_digest).items() if d != mine}
    if other:
        raise EngineError(f"workers {sorted(other)} run other code than this checkout "
                          f"(code digest {mine}, theirs {sorted(set(other.values()))}): "
                          f"the same checkout and ./spm setup on every worker host")
