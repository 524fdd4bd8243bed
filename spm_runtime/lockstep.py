"""The simulator's lockstep bookkeeping (no ROS import): which commands are admitted (tag, run,
step, the plant's input limit), the commands of a step, the pacing of realtime mode, and the
simulator's own recording of the run."""

from __future__ import annotations

import math
import time
from array import array
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np

from aec_node.kinds import settings_schema
from aec_node.settings import settings_for_node
from spm_runtime.auth import REPLAY_WINDOW_STEPS, CommandSigner, RunKeys
from spm_runtime.live import LiveFeed
from spm_runtime.mcap_format import McapRunWriter, RunChannel
from spm_sim import interface
from spm_sim.interface import MachineId
from spm_sim.sensors import undelivered_input

# The recording's batch (RunRecording): a lockstep step records about 115 messages (54
# measurements, 54 commands, the snapshot, /grid/status, /clock, the statuses that came).
FLUSH_MESSAGES = 1024
LAG_PERCENTILES = {"p50": 50.0, "p99": 99.0, "p99.9": 99.9}  # realtime: Pacing.summary


def lag_field(name: str) -> str:
    """SimulatorStatus's field of a LAG_PERCENTILES entry: p99.9 -> lag_p999_ms."""
    return f"lag_{name.replace('.', '')}_ms"


class Verdict(Enum):
    APPLY = "apply"  # the first valid command of the current step: take it
    LATE = "late"  # a valid answer to a recent earlier step (realtime: held if nothing newer)
    DUPLICATE = "duplicate"  # the same command again (a re-send answered from cache): ignored
    REFUSED = "refused"  # genuine but unusable (u not finite)
    INTRUSION = "intrusion"  # not the genuine controller's command for this step: refused


@dataclass(frozen=True)
class Admission:
    verdict: Verdict
    u: float = math.nan  # APPLY / LATE: the input to take, clamped to the plant's limit
    reason: str = ""  # REFUSED / INTRUSION: why
    step: int = -1  # APPLY / LATE: the step the command answers


class CommandGate:
    """Admits a machine's commands: only its genuine controller's, for the current step, once.

    A command is the genuine one when it names the topic's machine, carries this run's id and
    a valid tag (spm_runtime.auth), or when it comes from the machine's own controller node in
    this process (composed runs' direct routes: :meth:`admit_own`, no wire to forge it on).
    The first genuine command of a step is applied, clamped to the machine's input limit; the
    same command again (step, u and status: a valid tag is a function of them) is a duplicate
    (the lockstep re-sends samples, and a controller answers a repeat from its cache); anything
    else is an intrusion: another machine's index, another run's id, an invalid tag, a second
    different genuine command, a future step, or a step more than REPLAY_WINDOW_STEPS back.
    """

    def __init__(self, keys: RunKeys, limits: np.ndarray,
                 window: int = REPLAY_WINDOW_STEPS) -> None:
        self.m = len(limits)
        self.run_id = keys.run_id
        self.signers: list[CommandSigner] = [keys.signer(machine)
                                             for machine in MachineId.all(self.m)]
        self.limits = np.asarray(limits, dtype=float)  # |u| <= limit; inf = none
        self.window = window
        ring = window + 1  # steps current - window .. current
        # the admitted commands of the window, (u, status) by step slot and machine: a
        # command and its copies on either path (DDS or a direct route) are one command
        self._step_of = [[-1] * self.m for _ in range(ring)]
        self._command_of: list[list[tuple[float, int] | None]] = [[None] * self.m
                                                                  for _ in range(ring)]
        self._taken: list[tuple[float, int] | None] = [None] * self.m  # in the open step
        self.intrusions = 0
        self.clamped = 0
        self.intruded_now: list[int] = []  # 0-based positions, this step
        self.clamped_now: list[int] = []
        # this step's intrusions and new clamps, for /grid/events: (kind, position, text)
        self.reports: list[tuple[str, int, str]] = []
        self._clamping = np.zeros(self.m, dtype=bool)
        self._reported: set[tuple[int, str]] = set()  # (position, kind) reported this step

    def open_step(self) -> None:
        """A new step (or step 0 again when the run starts): its first valid command is taken
        (reports are taken by whoever publishes them: take_reports)."""
        self._taken = [None] * self.m
        self.intruded_now, self.clamped_now = [], []
        self._reported: set[tuple[int, str]] = set()

    def take_reports(self) -> list[tuple[str, int, str]]:
        reports, self.reports = self.reports, []
        return reports

    def admit(self, j: int, current: int, index: int, step: int, u: float, status: int,
              run_id: bytes, tag: bytes) -> Admission:
        """Verdict on a command received on machine position j's topic at step ``current``."""
        machine = MachineId.from_position(j)
        if index != machine:
            return self._intrusion(j, "machine", f"claims machine {index}")
        if bytes(run_id) != self.run_id:
            return self._intrusion(j, "run", f"another run's (run id {bytes(run_id).hex()[:8]}..)")
        if not self.signers[j].valid(index, step, u, status, tag):
            return self._intrusion(j, "tag", f"invalid tag (step {step})")
        return self.admit_own(j, current, step, u, status)

    def admit_own(self, j: int, current: int, step: int, u: float, status: int) -> Admission:
        """Verdict on a genuine command for machine position j at step ``current``: one that
        passed :meth:`admit`'s checks, or that machine j's controller node of this process
        handed over directly."""
        if step > current:
            return self._intrusion(j, "future", f"a genuine command for a future step {step}")
        if step < current - self.window:
            return self._intrusion(j, "replay", f"replay of step {step}")
        command = (u, status)
        taken = self._taken[j] if step == current else self._admitted(j, step)
        if taken == command:
            return Admission(Verdict.DUPLICATE)
        if taken is not None:
            return self._intrusion(j, "second", f"a second, different valid command for step "
                                              f"{step}")
        if not math.isfinite(u):
            return Admission(Verdict.REFUSED,
                             reason=f"non-finite u from machine {int(MachineId.from_position(j))}")
        self._remember(j, step, command)
        if step == current:
            self._taken[j] = command
            return Admission(Verdict.APPLY, self._clamp(j, u, step), step=step)
        return Admission(Verdict.LATE, self._clamp(j, u, step), step=step)

    def _admitted(self, j: int, step: int) -> tuple[float, int] | None:
        slot = step % len(self._step_of)
        return self._command_of[slot][j] if self._step_of[slot][j] == step else None

    def _remember(self, j: int, step: int, command: tuple[float, int]) -> None:
        slot = step % len(self._step_of)
        self._step_of[slot][j], self._command_of[slot][j] = step, command

    def _intrusion(self, j: int, kind: str, why: str) -> Admission:
        """Counted every time; reported once per machine, kind and step (a flood of one kind
        is one event per step)."""
        self.intrusions += 1
        text = f"machine {int(MachineId.from_position(j))}: refused a command, {why}"
        if j not in self.intruded_now:
            self.intruded_now.append(j)
        if (j, kind) not in self._reported:
            self._reported.add((j, kind))
            self.reports.append((interface.EVENT_INTRUSION, j, text))
        return Admission(Verdict.INTRUSION, reason=text)

    def _clamp(self, j: int, u: float, step: int) -> float:
        limit = self.limits[j]
        if abs(u) <= limit:
            self._clamping[j] = False
            return u
        self.clamped += 1
        self.clamped_now.append(j)
        if not self._clamping[j]:  # reported when it starts, counted every time
            self.reports.append((interface.EVENT_CLAMPED, j, (
                f"machine {int(MachineId.from_position(j))}: u = {u:.6g} pu clamped to the "
                f"plant's limit {limit:g} pu (step {step})")))
        self._clamping[j] = True
        return math.copysign(limit, u)


# the kinds whose u the shared `limit` group bounds (aec_node.base.OutputLimit); a plug-in
# kind has its symmetric u_max only
FIELD_LIMITED_KINDS = ("aec", "rnc")


def input_limits(document: dict, kinds: list[str],
                 field_limits: Sequence[tuple[float, float]] | None = None) -> np.ndarray:
    """Each machine's |u| limit for the plant: the u_max its controller is configured with
    (u_max of its kind's section of the parameters file: aec.u_max, rnc.u_max, a plug-in's,
    the one place it is set; 0 there means none: inf), and 0 for kind none (no
    supplementary input). Where the controller's `limit.mode` is `ceiling` or `forcing` its
    u may reach the unit's field-voltage floor and ceiling from E_fd0 (docs/controllers.md,
    "Output limits"): the plant's limit is then the field circuit's span, ceiling − floor
    (`field_limits`, each unit's (floor, ceiling): spm_sim.simulator.unit_field_limits),
    which bounds any u those modes give whatever E_fd0 is, and still stops a runaway one."""
    limits = np.zeros(len(kinds))
    for machine, kind in zip(MachineId.all(len(kinds)), kinds, strict=True):
        settings = settings_for_node(document, machine.controller_node)
        section = settings.section(kind)
        schema = settings_schema(kind)
        if section is None and schema is not None:  # a plug-in kind the file does not set
            section = schema()
        if section is None:  # kind none: no supplementary input
            continue
        u_max = section.u_max if section.u_max > 0 else math.inf
        if kind in FIELD_LIMITED_KINDS and settings.limit.mode != "symmetric":
            if field_limits is None:
                raise ValueError(f"{machine.controller_node}: limit.mode "
                                 f"{settings.limit.mode} needs the units' field limits")
            floor, ceiling = field_limits[machine.position]
            if math.isfinite(ceiling - floor):  # a unit without exciter data: u_max (base.py)
                u_max = max(u_max, ceiling - floor)
        limits[machine.position] = u_max
    return limits


@dataclass
class CommandBoard:
    """The commands of the current step, and the bookkeeping of missed ones.

    Each machine's input comes with the step of the command it was taken from (``u_step``,
    -1 for none yet): in realtime a late answer is held only when it answers a newer step
    than the input it would replace, so a random delay that reorders two late answers (or a
    late answer that arrives after a newer one was applied) never puts an older step's
    command back (test/test_links.py)."""

    m: int
    missing_policy: str
    lost_after: int
    u_applied: np.ndarray = field(init=False)
    u_new: np.ndarray = field(init=False)
    answered: np.ndarray = field(init=False)
    late: np.ndarray = field(init=False)  # realtime: a command for an earlier step came in
    consecutive_misses: np.ndarray = field(init=False)
    u_step: np.ndarray = field(init=False)  # the step u_applied answers, per machine
    u_new_step: np.ndarray = field(init=False)  # the step u_new answers
    missed_total: int = 0
    rejected_now: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.u_applied = np.zeros(self.m)
        self.u_new = np.zeros(self.m)
        self.answered = np.zeros(self.m, dtype=bool)
        self.late = np.zeros(self.m, dtype=bool)
        self.consecutive_misses = np.zeros(self.m, dtype=int)
        self.u_step = np.full(self.m, -1, dtype=np.int64)
        self.u_new_step = np.full(self.m, -1, dtype=np.int64)

    def open_step(self) -> None:
        self.answered[:] = False
        self.late[:] = False
        self.rejected_now = []
        self.u_new_step[:] = self.u_step

    def skip(self, machines: np.ndarray) -> None:
        """No sample went to these machines (dropped by the sensors): nothing to wait for,
        their input follows the missing-command policy (spm_sim.sensors, as in-process)."""
        for j in machines:
            self.u_new[j] = undelivered_input(float(self.u_applied[j]), self.missing_policy)
            self.answered[j] = True

    def take(self, j: int, admission: Admission, realtime: bool) -> bool:
        """What the gate's verdict on machine j's command means for this step's input; False
        when the command was refused (REFUSED, INTRUSION)."""
        if admission.verdict is Verdict.APPLY:
            self.accept(j, admission.u, admission.step)
        elif admission.verdict is Verdict.LATE and realtime:
            self.accept_late(j, admission.u, admission.step)
        return admission.verdict not in (Verdict.REFUSED, Verdict.INTRUSION)

    def accept(self, j: int, u: float, step: int) -> None:
        """The answer to the current step."""
        self.u_new[j] = u
        self.u_new_step[j] = step
        self.answered[j] = True

    def accept_late(self, j: int, u: float, step: int) -> bool:
        """Realtime: the answer to an earlier step, held if nothing newer comes; never over
        the answer to a newer step (this step's, a later late one's, or the input held from
        a step before). Whether it was taken."""
        if self.answered[j] or step <= self.u_new_step[j]:
            return False
        self.u_new[j] = u
        self.u_new_step[j] = step
        self.late[j] = True
        return True

    def close_step(self) -> tuple[list[int], list[int], list[int]]:
        """Apply the step's commands; returns (missed, newly lost, rejoined) 0-based indices."""
        missed = np.flatnonzero(~self.answered)
        rejoined = np.flatnonzero(self.answered & (self.consecutive_misses >= self.lost_after))
        took = self.answered | self.late
        self.u_applied[took] = self.u_new[took]
        self.u_step[took] = self.u_new_step[took]
        if self.missing_policy == "zero":
            self.u_applied[missed] = 0.0
        self.consecutive_misses[self.answered] = 0
        self.consecutive_misses[missed] += 1
        self.missed_total += len(missed)
        lost = np.flatnonzero(self.consecutive_misses == self.lost_after)
        return missed.tolist(), lost.tolist(), rejoined.tolist()

    @property
    def all_answered(self) -> bool:
        return bool(self.answered.all())

    @property
    def lost(self) -> np.ndarray:
        """Machines whose controller missed lost_after steps in a row: not waited for (their
        input held or zeroed by the missing-command policy) until they answer again."""
        return self.consecutive_misses >= self.lost_after

    @property
    def awaited_answered(self) -> bool:
        """Every machine answered, but the lost ones (a dead controller stalls nothing)."""
        return bool((self.answered | self.lost).all())

    def awaited_unanswered(self) -> np.ndarray:
        """Positions still awaited this step (re-sent their sample)."""
        return np.flatnonzero(~self.answered & ~self.lost)


@dataclass
class Pacing:
    """Realtime mode: how far behind the wall clock each step started (its lag)."""

    period_s: float
    overruns: int = 0  # steps that started a whole period (or more) late
    max_lag_s: float = 0.0
    # every step's lag, for its distribution (8 bytes a step: 2.9 MB for an hour at 100 Hz)
    lags_s: array = field(default_factory=lambda: array("d"))

    def started(self, lag_s: float) -> None:
        self.max_lag_s = max(self.max_lag_s, lag_s)
        self.overruns += lag_s >= self.period_s
        self.lags_s.append(lag_s)

    def percentiles_ms(self) -> dict[str, float]:
        """p50, p99, p99.9 and max of the steps' lags, ms (zeros before the first step)."""
        if not self.lags_s:
            return dict.fromkeys(LAG_PERCENTILES, 0.0) | {"max": 0.0}
        lags = 1e3 * np.frombuffer(self.lags_s, dtype=float)
        out = {name: float(np.percentile(lags, q)) for name, q in LAG_PERCENTILES.items()}
        return out | {"max": float(lags.max())}

    def status_fields(self, final: bool) -> dict[str, float | int]:
        """SimulatorStatus's realtime fields: overruns and max lag at every step, the
        percentiles in the run's last status (NaN before: each would sort every lag so far)."""
        p = self.percentiles_ms() if final else dict.fromkeys(LAG_PERCENTILES, math.nan)
        return {"overruns": self.overruns, "max_lag_ms": self.max_lag_s * 1e3,
                **{lag_field(name): p[name] for name in LAG_PERCENTILES}}

    def exceeds(self, max_lag_s: float) -> bool:
        """The last step started more than max_lag_s late (0: no limit)."""
        return bool(max_lag_s > 0 and self.lags_s and self.lags_s[-1] > max_lag_s)

    def summary(self) -> str:
        p = self.percentiles_ms()
        return (f"realtime: {self.overruns} overruns, lag p50 {p['p50']:.2f} ms, p99 "
                f"{p['p99']:.2f} ms, p99.9 {p['p99.9']:.2f} ms, max lag {p['max']:.1f} ms")


class RunRecording:
    """The simulator's own MCAP recording of the run: bytes as sent and as received.

    Messages are held and written to the file in batches (flush_if_full, once per step, and
    close): a write costs several times more as one of a step's many calls between a run's
    other work, whose code and data have left the caches by then, than in a loop of writes
    (docs/design.md, "Recording"). They are held in three lists (channel,
    bytes, log time) so that holding them allocates nothing the garbage collector tracks.
    A killed simulator loses the held messages with the chunk being filled; a closed one
    writes them."""

    def __init__(self, path: Path, metadata: dict[str, str], n_machines: int,
                 live: LiveFeed | None = None, compression: str = "zstd") -> None:
        self.writer = McapRunWriter(path, metadata, live, compression)
        self.channels = {spec.topic: self.writer.add_channel(spec.topic, spec.type_name)
                         for spec in interface.run_topics(n_machines)}
        machines = interface.MachineId.all(n_machines)  # the hot path's channels, by position
        self._measurement = [self.channels[m.measurement_topic] for m in machines]
        self._command = [self.channels[m.command_topic] for m in machines]
        self._held_channels: list[RunChannel] = []
        self._held_data: list[bytes] = []
        self._held_times: list[int] = []

    def _hold(self, channel: RunChannel, data: bytes, log_time_ns: int) -> None:
        self._held_channels.append(channel)
        self._held_data.append(data)
        self._held_times.append(log_time_ns)

    def write(self, topic: str, data: bytes, log_time_ns: int | None = None) -> None:
        """Record a message (log time: now, or when it was taken)."""
        self._hold(self.channels[topic], data,
                   time.time_ns() if log_time_ns is None else log_time_ns)

    def write_measurement(self, j: int, data: bytes, log_time_ns: int) -> None:
        self._hold(self._measurement[j], data, log_time_ns)

    def write_command(self, j: int, data: bytes) -> None:
        self._hold(self._command[j], data, time.time_ns())

    def flush_if_full(self) -> None:
        """Write the held messages once there are FLUSH_MESSAGES (about 9 steps of them)."""
        if len(self._held_data) >= FLUSH_MESSAGES:
            self.flush()

    def flush(self) -> None:
        self.writer.write_all(self._held_channels, self._held_data, self._held_times)
        self._held_channels, self._held_data, self._held_times = [], [], []

    def close(self) -> None:
        self.flush()
        self.writer.close()
