"""Contingency sets: the disturbances a screen runs, each a variant of one scenario.

A contingency is a disturbance that starts at t_start and, if it is a fault, is cleared
t_clear later (the clearing time a CCT search varies). Both parts are lists of the
scenario's own event kinds (spm_sim.events) without their times:

    Contingency(id="n-1:89-92:1", kind="n-1",
                start=({"kind": "bus_fault", "bus": 89},),
                clear=({"kind": "fault_clear", "bus": 89},
                       {"kind": "line_outage", "from_bus": 89, "to_bus": 92, "circuit": 1}))

Generated sets (ids are stable: they name buses and branches by their case numbers, never by
a row index, so they do not change when a case's tables are reordered):
  bus-faults   a bolted three-phase fault (r = 0, x = 1e-4 pu, the events' default) at
               every bus, cleared by removing it: ``bus_fault:<bus>``
  n-1          a fault at the from-bus end of every in-service branch, cleared by tripping
               the branch: ``n-1:<from>-<to>:<circuit>``; a branch whose trip islands part
               of the network is left out and listed with the reason (skipped)
  load-steps   a step down of LOAD_STEP_FRACTION of every load bus's load (the load_shed
               event; no clearing, so no CCT): ``load_step:<bus>``
  gen-trip     the trip of every in-service unit (the gen_trip event: its breaker opens,
               no clearing, so no CCT): ``gen_trip:<bus>:<k>``, the k-th unit at that bus in
               generator-table order (the event names the unit by its 1-based machine
               index); a unit whose loss would leave its part of the network without a unit
               is left out and listed with the reason (skipped)
A contingency file (YAML) lists the user's own:

    contingencies:
      - id: fault_89_trip_89_92          # unique; letters, digits and _ - : . only
        description: fault at 89, cleared by opening 89-92
        start: [{kind: bus_fault, bus: 89}]
        clear: [{kind: fault_clear, bus: 89}, {kind: line_outage, from_bus: 89, to_bus: 92}]
      - id: outage_30_38                 # no clear: not a fault, no CCT
        start: [{kind: line_outage, from_bus: 30, to_bus: 38}]

Every contingency is checked against the scenario (buses, branches, event fields) when the
set is built, so a bad file or an unknown bus fails before any simulation starts.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from spm_sim.case import Case, load_case
from spm_sim.interface import MachineId
from spm_sim.scenario import Scenario, ScenarioError

LOAD_STEP_FRACTION = 0.2  # load-steps: the share of a bus's load that is dropped
# The seed of the training/test split of a set (ContingencySet.split) that settings are tuned
# on and judged on (docs/screening.md, "Tuning on one part, judging on the other").
SPLIT_SEED = 30
ID_PATTERN = re.compile(r"^[A-Za-z0-9_.:-]+$")
CONTINGENCY_KEYS = {"id", "description", "start", "clear"}


class ContingencyError(ValueError):
    """A contingency set that cannot be built: names the file or set, the contingency and
    what is wrong."""


@dataclass(frozen=True)
class Contingency:
    id: str
    kind: str  # the set it comes from: bus-faults | n-1 | load-steps | gen-trip | file
    start: tuple[dict, ...]
    clear: tuple[dict, ...] = ()
    description: str = ""

    @property
    def is_fault(self) -> bool:
        """Cleared after a clearing time: it has a critical clearing time."""
        return bool(self.clear)

    def events(self, t_start: float, t_clear: float | None = None) -> list[dict]:
        """The scenario events: the start at t_start, the clearing at t_start + t_clear."""
        events = [{"t": t_start, **e} for e in self.start]
        if self.clear:
            if t_clear is None or t_clear < 0:
                raise ValueError(f"contingency {self.id}: a clearing time >= 0 is needed")
            t = round(t_start + t_clear, 9)  # 0.2 + 0.1 as 0.3, not 0.30000000000000004
            events += [{"t": t, **e} for e in self.clear]
        return events

    def scenario(self, base: Scenario, t_start: float, t_clear: float | None,
                 t_end: float) -> Scenario:
        """The base scenario with this disturbance as its only events, ending at t_end."""
        return base.with_(name=f"{base.name}_{self.id.replace(':', '_')}", t_end=t_end,
                          events=self.events(t_start, t_clear))

    def to_dict(self) -> dict:
        return {"id": self.id, "kind": self.kind, "description": self.description,
                "start": [dict(e) for e in self.start], "clear": [dict(e) for e in self.clear]}


@dataclass
class ContingencySet:
    name: str
    contingencies: list[Contingency]
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (id, why not screened)

    def __len__(self) -> int:
        return len(self.contingencies)

    def split(self, part: str, seed: int = SPLIT_SEED, share: float = 0.5) -> ContingencySet:
        """The training or test part (part "train" | "test") of a split fixed by the seed:
        a contingency is in the training part when the hash of "seed:id" falls below the
        share, so the split of an id does not depend on the rest of the set."""
        if part not in ("train", "test"):
            raise ContingencyError(f"split part must be 'train' or 'test', got {part!r}")
        if not 0.0 < share < 1.0:
            raise ContingencyError(f"split share must be in (0, 1), got {share}")
        train = [c for c in self.contingencies if _unit_hash(f"{seed}:{c.id}") < share]
        kept = train if part == "train" else [c for c in self.contingencies if c not in train]
        return ContingencySet(f"{self.name} ({part}, seed {seed})", kept, self.skipped)

    def select(self, ids: Iterable[str]) -> ContingencySet:
        """The contingencies with these ids, in the given order (unknown ids: an error)."""
        by_id = {c.id: c for c in self.contingencies}
        ids = list(ids)
        unknown = [i for i in ids if i not in by_id]
        if unknown:
            raise ContingencyError(f"set {self.name}: no contingency {unknown[0]!r} "
                                   f"(ids look like {self.contingencies[0].id!r})")
        return ContingencySet(self.name, [by_id[i] for i in ids], [])


# ----------------------------------------------------------------------------- generated
def _unit_hash(text: str) -> float:
    """A number in [0, 1) from the text's SHA-256: the same on every machine and run."""
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big") / 2.0 ** 64


def bus_faults(case: Case) -> ContingencySet:
    return ContingencySet("bus-faults", [
        Contingency(id=f"bus_fault:{b}", kind="bus-faults",
                    start=({"kind": "bus_fault", "bus": b},),
                    clear=({"kind": "fault_clear", "bus": b},),
                    description=f"three-phase fault at bus {b}, cleared")
        for b in case.bus_numbers.tolist()])


def _circuits(case: Case) -> list[tuple[int, int, int, int]]:
    """(row, from, to, circuit) of every in-service branch; circuit counts the parallel
    branches between the same two buses in table order, as spm_sim.events does."""
    f = case.branch["F_BUS"].astype(int)
    t = case.branch["T_BUS"].astype(int)
    seen: dict[frozenset, int] = {}
    out = []
    for row in range(case.n_branch):
        pair = frozenset((int(f[row]), int(t[row])))
        seen[pair] = seen.get(pair, 0) + 1
        if case.branch["BR_STATUS"][row] != 0:
            out.append((row, int(f[row]), int(t[row]), seen[pair]))
    return out


def islanded_buses(case: Case, out_rows: Iterable[int] = ()) -> list[int]:
    """Bus numbers cut off from the largest connected part when these branch rows are out
    (besides those already out of service)."""
    status = case.branch["BR_STATUS"] != 0
    status[list(out_rows)] = False
    rows = case.bus_rows(case.branch["F_BUS"][status]), case.bus_rows(case.branch["T_BUS"][status])
    n = case.n_bus
    graph = coo_matrix((np.ones(len(rows[0])), rows), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    main = np.argmax(np.bincount(labels))
    return case.bus_numbers[labels != main].tolist()


def n_minus_1(case: Case) -> ContingencySet:
    contingencies, skipped = [], []
    for row, f, t, c in _circuits(case):
        cid = f"n-1:{f}-{t}:{c}"
        cut = islanded_buses(case, [row])
        if cut:
            skipped.append((cid, f"tripping {f}-{t} islands bus(es) {cut}"))
            continue
        contingencies.append(Contingency(
            id=cid, kind="n-1", start=({"kind": "bus_fault", "bus": f},),
            clear=({"kind": "fault_clear", "bus": f},
                   {"kind": "line_outage", "from_bus": f, "to_bus": t, "circuit": c}),
            description=f"fault at bus {f}, cleared by tripping {f}-{t} (circuit {c})"))
    return ContingencySet("n-1", contingencies, skipped)


def load_steps(case: Case) -> ContingencySet:
    buses = case.bus_numbers[case.bus["PD"] > 0].tolist()
    return ContingencySet("load-steps", [
        Contingency(id=f"load_step:{b}", kind="load-steps",
                    start=({"kind": "load_shed", "bus": b, "fraction": LOAD_STEP_FRACTION},),
                    description=f"{LOAD_STEP_FRACTION:.0%} of bus {b}'s load dropped")
        for b in buses])


def gen_trips(case: Case) -> ContingencySet:
    units = np.flatnonzero(case.gen["GEN_STATUS"] > 0)  # machine j + 1 is units[j]
    buses = case.gen["GEN_BUS"][units].astype(int)
    labels = _network_parts(case)
    part_of = {int(b): labels[k] for k, b in enumerate(case.bus_numbers.tolist())}
    units_in_part = np.bincount([part_of[int(b)] for b in buses], minlength=labels.max() + 1)
    contingencies, skipped, seen = [], [], {}
    for j, (row, bus) in enumerate(zip(units.tolist(), buses.tolist(), strict=True)):
        seen[bus] = seen.get(bus, 0) + 1
        cid = f"gen_trip:{bus}:{seen[bus]}"
        name = MachineId.from_position(j).name
        if units_in_part[part_of[bus]] < 2:
            skipped.append((cid, f"tripping {name} leaves its part of the network (bus {bus}) "
                                 f"without a unit"))
            continue
        contingencies.append(Contingency(
            id=cid, kind="gen-trip", start=({"kind": "gen_trip",
                                                  "machine": int(MachineId.from_position(j))},),
            description=f"trip of {name} at bus {bus} "
                        f"({float(case.gen['PG'][row]):.0f} MW dispatched)"))
    return ContingencySet("gen-trip", contingencies, skipped)


def _network_parts(case: Case) -> np.ndarray:
    """Per bus row, the label of its connected part of the in-service network."""
    status = case.branch["BR_STATUS"] != 0
    rows = case.bus_rows(case.branch["F_BUS"][status]), case.bus_rows(case.branch["T_BUS"][status])
    graph = coo_matrix((np.ones(len(rows[0])), rows), shape=(case.n_bus, case.n_bus))
    return connected_components(graph, directed=False)[1]


GENERATED_SETS = {"bus-faults": bus_faults, "n-1": n_minus_1, "load-steps": load_steps,
                  "gen-trip": gen_trips}


# ----------------------------------------------------------------------------- from a file
def _events_of(src: str, cid: str, key: str, value: object) -> tuple[dict, ...]:
    if value is None:
        return ()
    if not isinstance(value, list) or not all(isinstance(e, dict) for e in value):
        raise ContingencyError(f"{src}: contingency {cid!r}: '{key}' must be a list of "
                               f"events {{kind: ..., ...}} (no 't': the screen times them)")
    for e in value:
        if "t" in e:
            raise ContingencyError(f"{src}: contingency {cid!r}: '{key}' events take no 't' "
                                   f"(the start is the screen's t_start, the clearing "
                                   f"t_start + the clearing time)")
    return tuple(dict(e) for e in value)


def read_contingency_file(path: str | Path) -> ContingencySet:
    """A user's contingency list (the module's docstring shows the format)."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ContingencyError(f"{path}: cannot read ({exc.strerror})") from exc
    except yaml.YAMLError as exc:
        raise ContingencyError(f"{path}: not valid YAML ({exc})") from exc
    items = doc.get("contingencies") if isinstance(doc, dict) else None
    if not isinstance(items, list) or not items:
        raise ContingencyError(f"{path}: expected a mapping with a non-empty list "
                               f"'contingencies:'")
    out, seen = [], set()
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise ContingencyError(f"{path}: contingencies[{i}]: expected a mapping")
        unknown = sorted(set(item) - CONTINGENCY_KEYS)
        if unknown:
            raise ContingencyError(f"{path}: contingencies[{i}]: unknown key {unknown[0]!r}; "
                                   f"allowed {sorted(CONTINGENCY_KEYS)}")
        cid = item.get("id")
        if not isinstance(cid, str) or not ID_PATTERN.match(cid):
            raise ContingencyError(f"{path}: contingencies[{i}].id: expected a string of "
                                   f"letters, digits and _ - : . , got {cid!r}")
        if cid in seen:
            raise ContingencyError(f"{path}: contingency id {cid!r} appears twice")
        seen.add(cid)
        start = _events_of(str(path), cid, "start", item.get("start"))
        if not start:
            raise ContingencyError(f"{path}: contingency {cid!r}: 'start' is missing or empty")
        out.append(Contingency(id=cid, kind="file", start=start,
                               clear=_events_of(str(path), cid, "clear", item.get("clear")),
                               description=str(item.get("description", ""))))
    return ContingencySet(path.stem, out)


# ----------------------------------------------------------------------------- entry point
def contingency_set(name: str | Path, scenario: Scenario) -> ContingencySet:
    """A generated set by name (GENERATED_SETS) or a contingency file, on the scenario's case,
    every contingency validated against the scenario (ContingencyError otherwise)."""
    if str(name) in GENERATED_SETS:
        found = GENERATED_SETS[str(name)](load_case(scenario.case))
    elif Path(name).suffix in (".yaml", ".yml") or Path(name).is_file():
        found = read_contingency_file(name)
    else:
        raise ContingencyError(f"unknown contingency set {str(name)!r}: one of "
                               f"{sorted(GENERATED_SETS)} or a YAML file")
    if not found.contingencies:
        raise ContingencyError(f"set {found.name}: no contingency to screen")
    for c in found.contingencies:
        validate_contingency(c, scenario, found.name)
    return found


def validate_contingency(c: Contingency, scenario: Scenario, where: str) -> None:
    """The contingency's events against the scenario's case (the scenario schema's checks)."""
    t_start = min(scenario.dt_control, scenario.t_end)
    try:
        c.scenario(scenario, t_start, 0.0 if c.is_fault else None, scenario.t_end)
    except ScenarioError as exc:
        detail = str(exc).split(": ", 1)[-1]
        raise ContingencyError(f"{where}: contingency {c.id!r}: {detail}") from None
