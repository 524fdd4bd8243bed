"""The one trajectory type: every sample of a run, offline or recorded, in arrays.

A :class:`Trajectory` holds what the simulator's snapshot holds at every control sample
(spm_msgs/SystemSnapshot: bus voltages, machine states and outputs, the applied u), the
events, and what is known about the run. The offline closed loop
(``spm_sim.simulator.run``, ``aec_node.closed_loop``) builds one; the MCAP reader
(``spm_analysis.runs.read_run``) builds one from a recording; metrics, reports and figures
take one. Arrays are sample-major: (n samples,) and (n, m machines) or (n, b buses), per unit
on the system base, angles in rad, ω in rad/s, t in s.

File format of ``save``/``load`` (for offline runs): ``<path>.npz`` with the arrays and a
0-d ``metadata`` string holding the JSON of the rest; ``<path>.json`` a copy of that JSON for
people and other tools.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from spm_sim.interface import MachineId

BUS_FIELDS = ("bus_v", "bus_theta")
MACHINE_FIELDS = ("delta", "omega", "p_e", "q_e", "e_q_prime", "e_d_prime", "e_fd", "u")


@dataclass(frozen=True)
class EventRecord:
    """One applied event (the fields of spm_msgs/ScenarioEvent)."""

    t: float
    kind: str
    bus: int
    from_bus: int
    to_bus: int
    value: float
    description: str


@dataclass(frozen=True)
class CommandSeries:
    """One machine's commands (ExcitationCommand) of a recording, sorted by step."""

    machine_index: int  # 1-based
    t: np.ndarray
    step: np.ndarray
    u: np.ndarray
    status: np.ndarray
    controller_kind: str


@dataclass(frozen=True)
class RunMetadata:
    """What the run was: the recorder's ``spm_aec`` metadata record, or the offline run's."""

    scenario_name: str = ""
    scenario_yaml: str = ""
    controller_kind: str = ""
    parameters_yaml: str = ""
    software_version: str = ""
    run_overrides: str = ""  # JSON: what the launcher changed of the scenario (t_end, ...)
    message_layout: str = ""  # spm_msgs layout of the file ("" in files before it: layout 1)
    run_id: str = ""  # hex; "" in files before it
    present: bool = False  # a recording carried the spm_aec metadata record

    @property
    def layout(self) -> int:
        """The file's message layout: 1 (measurements untagged, no run id on /grid/* and the
        controllers' status) when the metadata does not say (spm_runtime.mcap_format)."""
        try:
            return int(self.message_layout) if self.message_layout else 1
        except ValueError:
            return 1

    def overrides(self) -> dict[str, Any]:
        try:
            value = json.loads(self.run_overrides) if self.run_overrides else {}
        except ValueError:
            return {}
        return value if isinstance(value, dict) else {}

    def scenario_value(self, key: str, default: Any = None) -> Any:
        """A scenario key as the run had it: the launcher's override, else the scenario
        file's value, else default."""
        if key in self.overrides():
            return self.overrides()[key]
        try:
            doc = yaml.safe_load(self.scenario_yaml) if self.scenario_yaml else {}
        except yaml.YAMLError:
            return default
        return doc.get(key, default) if isinstance(doc, dict) else default


@dataclass
class Trajectory:
    t: np.ndarray  # (n,) s
    step: np.ndarray  # (n,) lockstep index
    bus_numbers: np.ndarray  # (b,) case bus numbers
    machine_buses: np.ndarray  # (m,) terminal bus number of each machine
    bus_v: np.ndarray  # (n, b) pu
    bus_theta: np.ndarray  # (n, b) rad
    delta: np.ndarray  # (n, m) rad
    omega: np.ndarray  # (n, m) rad/s, speed deviation
    p_e: np.ndarray  # (n, m) pu
    q_e: np.ndarray
    e_q_prime: np.ndarray
    e_d_prime: np.ndarray
    e_fd: np.ndarray
    u: np.ndarray  # (n, m) input applied over the step that follows the sample
    active_event: list[str]
    events: list[EventRecord] = field(default_factory=list)
    metadata: RunMetadata = field(default_factory=RunMetadata)
    info: dict[str, Any] = field(default_factory=dict)  # run facts: solver, h, overrides, ...
    diverged: dict[str, Any] | None = None  # {t, machines (0-based), reason} if it diverged
    # what a recording adds (defaults for offline runs)
    path: Path | None = None
    commands: dict[int, CommandSeries] = field(default_factory=dict)
    final_state: str = ""  # last simulator state: "done", "diverged", "running", ... ("" unknown)
    final_message: str = ""
    missed_deadlines: int = 0
    complete: bool = True  # False: a recording cut short, or a run stopped early
    warnings: list[str] = field(default_factory=list)

    # -- shape and identity ---------------------------------------------------------------
    @property
    def n_machines(self) -> int:
        return len(self.machine_buses)

    @property
    def n_buses(self) -> int:
        return len(self.bus_numbers)

    @property
    def scenario_name(self) -> str:
        return self.metadata.scenario_name or (self.path.stem if self.path else "")

    @property
    def controller_kind(self) -> str:
        """From the metadata, else from the recorded commands, else "unknown"."""
        if self.metadata.controller_kind:
            return self.metadata.controller_kind
        kinds = {c.controller_kind for c in self.commands.values() if c.controller_kind}
        return kinds.pop() if len(kinds) == 1 else ("mixed" if kinds else "unknown")

    @property
    def label(self) -> str:
        return f"{self.scenario_name}/{self.controller_kind}"

    @property
    def finished(self) -> bool:
        """The run ended by itself: its horizon reached, or it diverged (a recording whose last
        simulator state is "running", or none, was interrupted or lost its final status)."""
        return self.final_state in ("done", "diverged")

    def event_times(self) -> tuple[float | None, float | None]:
        """Time of the first and of the last event (None when the run has none)."""
        if not self.events:
            return None, None
        times = sorted(e.t for e in self.events)
        return times[0], times[-1]

    def trips(self) -> dict[int, float]:
        """0-based machine -> time of its gen_trip event (its record's value is the unit's
        1-based index, spm_sim.events.event_record)."""
        return {MachineId(round(float(e.value))).position: float(e.t) for e in self.events
                if e.kind == "gen_trip" and np.isfinite(e.value) and e.value >= 1}

    def machines_online(self) -> np.ndarray:
        """(n, m) bool: machine j is in service at sample k (False from its gen_trip's time
        on: a sample at the event's time shows the state just after it)."""
        online = np.ones((len(self.t), self.n_machines), dtype=bool)
        for j, t_trip in self.trips().items():
            if 0 <= j < self.n_machines:
                online[self.t >= t_trip - 1e-9, j] = False
        return online

    # -- derived per-machine quantities ---------------------------------------------------
    @property
    def _terminal_rows(self) -> np.ndarray:
        row_of = {int(b): k for k, b in enumerate(self.bus_numbers)}
        return np.array([row_of[int(b)] for b in self.machine_buses], dtype=int)

    @property
    def v_t(self) -> np.ndarray:
        """(n, m) terminal voltage magnitude of each machine (its bus's voltage)."""
        return self.bus_v[:, self._terminal_rows]

    @property
    def theta_t(self) -> np.ndarray:
        """(n, m) terminal bus angle of each machine."""
        return self.bus_theta[:, self._terminal_rows]

    # -- files ----------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """<path>.npz (arrays + metadata JSON) and <path>.json; returns the .npz path."""
        p = Path(path)
        if p.suffix == ".npz":
            p = p.with_suffix("")
        p.parent.mkdir(parents=True, exist_ok=True)
        meta = json.dumps(self._description(), indent=1, default=_json_default)
        arrays = {name: getattr(self, name) for name in ("t", "step", "bus_numbers",
                                                         "machine_buses", *BUS_FIELDS,
                                                         *MACHINE_FIELDS)}
        np.savez_compressed(p.with_suffix(".npz"), metadata=np.array(meta),
                            active_event=np.array(self.active_event, dtype=str), **arrays)
        p.with_suffix(".json").write_text(meta + "\n")
        return p.with_suffix(".npz")

    def _description(self) -> dict[str, Any]:
        return {"metadata": dataclasses.asdict(self.metadata), "info": self.info,
                "diverged": self.diverged, "final_state": self.final_state,
                "final_message": self.final_message, "complete": self.complete,
                "events": [dataclasses.asdict(e) for e in self.events]}

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        p = Path(path)
        if p.suffix != ".npz":
            p = p.with_suffix(".npz")
        with np.load(p) as z:
            arrays = {k: z[k] for k in z.files if k not in ("metadata", "active_event")}
            doc = json.loads(str(z["metadata"]))
            active = [str(x) for x in z["active_event"]]
        return cls(**arrays, active_event=active,
                   metadata=RunMetadata(**doc["metadata"]), info=doc["info"],
                   diverged=doc["diverged"], final_state=doc["final_state"],
                   final_message=doc["final_message"], complete=doc["complete"],
                   events=[EventRecord(**e) for e in doc["events"]], path=p)


def _json_default(o: object) -> object:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


class TrajectoryRecorder:
    """Preallocated arrays for a run of known length (memory fixed up front); takes
    spm_sim.simulator.Snapshot objects sample by sample."""

    def __init__(self, n_samples: int, m: int, n_bus: int) -> None:
        self.k = 0
        self.t = np.full(n_samples, np.nan)
        self.step = np.zeros(n_samples, dtype=np.int64)
        self.arrays = {f: np.full((n_samples, n_bus), np.nan) for f in BUS_FIELDS}
        self.arrays.update({f: np.full((n_samples, m), np.nan) for f in MACHINE_FIELDS})
        self.active_event: list[str] = []

    def record(self, snap: Any) -> None:
        k = self.k
        self.t[k] = snap.t
        self.step[k] = snap.step
        for name, values in self.arrays.items():
            values[k] = getattr(snap, name)
        self.active_event.append(snap.active_event)
        self.k += 1

    def trajectory(self, bus_numbers: np.ndarray, machine_buses: np.ndarray,
                   **details: Any) -> Trajectory:
        """The samples recorded so far; details: events, metadata, info, diverged, ..."""
        k = self.k
        return Trajectory(t=self.t[:k].copy(), step=self.step[:k].copy(),
                          bus_numbers=np.asarray(bus_numbers).copy(),
                          machine_buses=np.asarray(machine_buses).copy(),
                          active_event=list(self.active_event),
                          **{name: v[:k].copy() for name, v in self.arrays.items()},
                          **details)
