"""A controller's check of the samples it is sent (no ROS import): only the simulator's genuine
sample of this run is answered (docs/security.md).

A sample is genuine when it carries the run's id and a valid tag of the machine's key over
its fields (spm_runtime.auth: the simulator tags each measurement as the controller tags each
command). A genuine sample more than REPLAY_WINDOW_STEPS older than the last one answered is a
replay (the lockstep's own re-sends and a delayed copy are a step or two late: those are stale,
ignored without a word, as before). Everything refused here is an intrusion: counted (the
controller's status carries the count), reported as a /grid/events report of kind
``measurement_intrusion`` when a kind first occurs and then at most once per REPORT_EVERY_STEPS
of the run, and never answered: an answer would be a validly tagged command for a step and
values the forger chose, so the controller's state and its u stay what the last genuine sample
made them (the plant holds that u, as for a rejected input).
"""

from __future__ import annotations

from typing import NamedTuple

from spm_runtime.auth import REPLAY_WINDOW_STEPS, CommandSigner
from spm_sim.measurement import LocalMeasurement

REPORT_EVERY_STEPS = 100  # one report per kind per 1 s of the run at dt_control = 10 ms


class ReceivedSample(NamedTuple):
    """A measurement as read from the wire, with what its check needs: the stamp's own fields
    (the tag covers them, not the float time), the quantities in tagged order, the tag."""

    measurement: LocalMeasurement
    run_id: bytes
    sec: int
    nanosec: int
    quantities: tuple[float, ...]
    tag: bytes


class SampleGate:
    """One controller's sample check: :meth:`refusal` says why a sample is not genuine."""

    def __init__(self, signer: CommandSigner, machine: int,
                 window: int = REPLAY_WINDOW_STEPS) -> None:
        self.signer, self.machine, self.window = signer, int(machine), window
        self.run_id = signer.run_id
        self.intrusions = 0
        self.by_kind: dict[str, int] = {}
        self._reported_at: dict[str, int] = {}  # kind -> the step of its last report
        self.reports: list[str] = []  # texts for /grid/events, taken by the node

    def refusal(self, sample: ReceivedSample, last_step: int | None, what: str = "measurement"
                ) -> str | None:
        """None for a genuine sample; else the intrusion's text (counted, maybe reported).
        last_step: the last step the controller answered (None before its first)."""
        m = sample.measurement
        if sample.run_id != self.run_id:
            return self._intrusion("run", f"another run's (run id {sample.run_id.hex()[:8]}..)",
                                   what, last_step)
        if not self.signer.sample_valid(m.machine_index, m.bus, m.step, sample.sec,
                                        sample.nanosec, sample.quantities, sample.tag):
            return self._intrusion("tag", f"invalid tag (step {m.step})", what, last_step)
        if last_step is not None and m.step < last_step - self.window:
            return self._intrusion("replay", f"replay of step {m.step}", what, last_step)
        return None

    def _intrusion(self, kind: str, why: str, what: str, last_step: int | None) -> str:
        self.intrusions += 1
        count = self.by_kind[kind] = self.by_kind.get(kind, 0) + 1
        text = f"machine {self.machine}: refused a {what}, {why}"
        now = -1 if last_step is None else last_step
        last = self._reported_at.get(kind)
        if last is None or now - last >= REPORT_EVERY_STEPS:
            self._reported_at[kind] = now
            self.reports.append(f"{text} ({count} of this kind so far)")
        return text

    def take_reports(self) -> list[str]:
        reports, self.reports = self.reports, []
        return reports
