"""Scenario files (config/scenarios/*.yaml): schema, loader and validator.

Schema (docs/design.md), every error names the file, the key and what is expected:
  name: str                      (required)
  case: str | {...}              config/<case>/, a directory of CSV tables, a MATPOWER .m file
                                 or a PSS/E .raw file (relative to the file allowed), or
                                 {raw: FILE, dyr: FILE, drop_unsupported: bool} /
                                 {matpower: FILE, drop_unsupported: bool} (docs/cases.md)
  dynamics: str                  config/<dynamics>.yaml or a file path; a .dyr file, or
                                 "dyr" for the case's own dyr: its GENROU machines and TGOV1
                                 governors (spm_sim.dynamics.load_dyr_dynamics)
  machine_model: two_axis | classical | genrou   (default two_axis; genrou, the only one
                                 with a dyr's dynamics, its default there)
  exciter_input: avr_summing | direct_efd | controller_es | none   (spm_sim.spm_model;
                                 default avr_summing)
  load_model: {kind: impedance} | {kind: zip, p_z, p_i, p_p, q_z, q_i, q_p, [v_low]}
  load_scale: float > 0          every load and every unit's dispatch times it, the power flow
                                 solved again (default 1: the case as it is)
  h: float > 0                   integration step, s
  dt_control: float              controller period, s, an integer multiple of h
  t_end: float > 0               horizon, s (a multiple of dt_control)
  controllers: {default: KIND, settings: {...}, roles: {KIND: ROLE}, <machine>: KIND}
                                 <machine> is a 1-based index or "machine_NN"; KIND an
                                 installed controller kind (spm_sim.controller_kinds: aec,
                                 rnc, none and the installed packages'); roles: whether a
                                 kind replaces the IEEE exciter with exciter_input
                                 controller_es (filled from the kinds' classes by
                                 aec_node.kinds.plant_scenario)
  events: [ {t, kind, ...} ]     spm_sim.events; 0 < t <= t_end; gen_trip's machine a
                                 1-based index or machine_NN, each unit tripped at most once
  solver: {tol, max_iter, max_angle_deviation, linear}   optional (spm_sim.simulator;
                                 linear: the sparse LU, superlu | klu | auto, spm_sim.sparse_lu)
  runtime: {...}                 runtime-only keys, passed through untouched
  measurement: {...}             sensors: noise, quantization, latency, drops (spm_sim.sensors);
                                 absent = ideal sensors
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from spm_sim.case import CaseError, CaseSpec, load_case
from spm_sim.controller_kinds import BESIDE_EXCITER, BUILTIN_ROLES, ROLES, kind_names
from spm_sim.dynamics import DynamicsError, resolve_dynamics_path
from spm_sim.events import EVENT_FIELDS, REQUIRED_FIELDS, Event, branch_row
from spm_sim.interface import MachineId
from spm_sim.loads import ZIP_KEYS
from spm_sim.paths import config_dir
from spm_sim.sensors import MeasurementConfigError, parse_measurement_config
from spm_sim.sparse_lu import BACKENDS as LU_BACKENDS
from spm_sim.spm_model import EXCITER_INPUTS

MACHINE_MODELS = ("two_axis", "classical", "genrou")
DYR_DYNAMICS = "dyr"  # dynamics: the scenario's case's own dyr file
TOP_KEYS = {"name", "case", "dynamics", "machine_model", "exciter_input", "load_model",
            "load_scale", "h",
            "dt_control", "t_end", "controllers", "events", "solver", "runtime", "description",
            "measurement"}
REQUIRED_KEYS = ("name", "case", "dynamics", "h", "dt_control", "t_end")
SOLVER_KEYS = {"tol": (int, float), "max_iter": (int,), "max_angle_deviation": (int, float),
               "linear": (str,)}


def scenario_dir() -> Path:
    """Where scenario names are looked up: config/scenarios."""
    return config_dir() / "scenarios"


class ScenarioError(ValueError):
    """A malformed scenario file: the message names the file, the key and what is expected."""


CASE_KEYS = {"raw", "dyr", "matpower", "drop_unsupported"}


@dataclass
class Scenario:
    name: str
    case: str | CaseSpec
    dynamics: str
    machine_model: str = "two_axis"
    exciter_input: str = "avr_summing"
    load_model: dict = field(default_factory=lambda: {"kind": "impedance"})
    load_scale: float = 1.0
    h: float = 0.01
    dt_control: float = 0.01
    t_end: float = 10.0
    controllers: dict = field(default_factory=lambda: {"default": "none"})
    events: list[Event] = field(default_factory=list)
    solver: dict = field(default_factory=dict)
    runtime: dict = field(default_factory=dict)
    measurement: dict = field(default_factory=dict)  # {} = ideal sensors (spm_sim.sensors)
    description: str = ""
    source: Path | None = None

    @property
    def n_samples(self) -> int:
        return round(self.t_end / self.dt_control)

    @property
    def substeps(self) -> int:
        return round(self.dt_control / self.h)

    def controller_kind(self, j: int) -> str:
        """Controller of machine j (0-based)."""
        return str(self.controllers.get(MachineId.from_position(j), self.controllers["default"]))

    def keeps_exciter(self, j: int) -> bool:
        """Whether machine j's (0-based) IEEE exciter stays with exciter_input controller_es:
        its controller kind acts beside the exciter (u at its summing junction; kind none:
        u = 0) instead of replacing it (E_fd = E_fd0 + u). The role comes from the scenario's
        controllers.roles, else the built-in kinds' own; a kind of neither is an error (the
        plant must not guess: aec_node.kinds.plant_scenario fills the roles)."""
        kind = self.controller_kind(j)
        role = self.controllers.get("roles", {}).get(kind, BUILTIN_ROLES.get(kind))
        if role is None:
            raise ScenarioError(
                f"{self.source or '<scenario>'}: controller kind '{kind}' of machine "
                f"{MachineId.from_position(j)}: the plant does not know whether it replaces "
                f"the IEEE exciter (controllers.roles; aec_node.kinds.plant_scenario gives "
                f"the kinds' own)")
        return role == BESIDE_EXCITER

    def with_controller_kinds(self, kinds: Sequence[str]) -> Scenario:
        """The same scenario with each machine's controller kind given (position order); the
        plant follows them where it depends on them (exciter_input controller_es)."""
        settings = {k: self.controllers[k] for k in ("settings", "roles")
                    if k in self.controllers}
        if len(set(kinds)) == 1:
            return self.with_(controllers={"default": kinds[0], **settings})
        return self.with_(controllers={"default": "none", **settings, **{
            MachineId.from_position(j): kind for j, kind in enumerate(kinds)}})

    def with_horizon(self, t_end: float) -> Scenario:
        """The same scenario ending at t_end (validated), without the events beyond it."""
        return self.with_(t_end=t_end, events=[e for e in self.events if e.t <= t_end])

    def to_document(self) -> dict:
        """The scenario as a file would hold it (validate_scenario reads it back as this
        scenario), e.g. to write one of a screen's contingencies as a scenario file."""
        doc = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "source"}
        doc["case"] = case_document(self.case)
        doc["controllers"] = {k if isinstance(k, str) else int(k): v
                              for k, v in self.controllers.items()}
        doc["events"] = [{"t": e.t, "kind": e.kind, **e.params} for e in self.events]
        return doc

    def with_(self, **changes) -> Scenario:
        """A copy with some fields changed (re-validated)."""
        d = self.to_document()
        d.update(changes)
        d["events"] = [{"t": e.t, "kind": e.kind, **e.params} if isinstance(e, Event) else e
                       for e in d["events"]]
        return validate_scenario(d, self.source or Path("<scenario>"))


def _err(src: Path, key: str, msg: str) -> ScenarioError:
    return ScenarioError(f"{src}: '{key}': {msg}")


def _number(src: Path, key: str, v: object, positive: bool = True) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise _err(src, key, f"expected a number, got {v!r}")
    if positive and v <= 0:
        raise _err(src, key, f"expected a number > 0, got {v!r}")
    return float(v)


def _is_multiple(a: float, b: float) -> bool:
    n = round(a / b)
    return n >= 1 and abs(n * b - a) <= 1e-9 * max(1.0, a)


def _resolve(src: Path, value: str, kind: str) -> str:
    """Case/dynamics given relative to the scenario file, else a config/ name."""
    if not isinstance(value, str) or not value:
        raise _err(src, kind, f"expected a name or path string, got {value!r}")
    rel = src.parent / value
    if rel.exists() and src.parent != Path():
        return str(rel)
    return value


def case_document(case: str | CaseSpec) -> str | dict:
    """A scenario's case as its file holds it: a name or path, or the mapping of a CaseSpec
    (so that a scenario written out, or changed with Scenario.with_, reads back the same)."""
    if not isinstance(case, CaseSpec):
        return case
    if case.kind == "csv":  # a directory of CSV tables has no dyr and nothing to drop
        return case.path
    doc: dict = {"raw" if case.kind == "raw" else "matpower": case.path}
    if case.dyr is not None:
        doc["dyr"] = case.dyr
    if case.drop_unsupported:
        doc["drop_unsupported"] = True
    return doc


def case_from_document(value: object, src: Path = Path("<scenario>")) -> str | CaseSpec:
    """A case as a scenario file holds it (a name or path, or the mapping) as Scenario.case;
    paths relative to src's folder where they exist there (ScenarioError when malformed)."""
    return _case(src, value)


def _case(src: Path, value: object) -> str | CaseSpec:
    """A case name or path, or a mapping {raw, dyr, drop_unsupported} /
    {matpower, drop_unsupported} (its files relative to the scenario file allowed)."""
    if isinstance(value, CaseSpec):  # a Scenario built in code rather than read from a file
        value = case_document(value)
    if not isinstance(value, dict):
        return _resolve(src, value, "case")  # type: ignore[arg-type]
    unknown = sorted(set(map(str, value)) - CASE_KEYS)
    if unknown:
        raise _err(src, f"case.{unknown[0]}", f"unknown key; allowed keys are "
                   f"{sorted(CASE_KEYS)}")
    files = [k for k in ("raw", "matpower") if k in value]
    if len(files) != 1:
        raise _err(src, "case", "a mapping names one case file: {raw: FILE, dyr: FILE} or "
                   "{matpower: FILE}")
    key = files[0]
    path = _resolve(src, value[key], f"case.{key}")
    suffix = ".raw" if key == "raw" else ".m"
    if not path.lower().endswith(suffix):
        raise _err(src, f"case.{key}", f"expected a {suffix} file, got {path!r}")
    dyr = None
    if "dyr" in value:
        if key != "raw":
            raise _err(src, "case.dyr", "a dyr file goes with a raw case")
        dyr = _resolve(src, value["dyr"], "case.dyr")
    drop = value.get("drop_unsupported", False)
    if not isinstance(drop, bool):
        raise _err(src, "case.drop_unsupported", f"expected true or false, got {drop!r}")
    return CaseSpec(path, dyr, drop)


def validate_scenario(doc: object, src: Path) -> Scenario:
    """Check a parsed scenario mapping; returns the Scenario or raises ScenarioError."""
    if not isinstance(doc, dict):
        raise ScenarioError(f"{src}: expected a mapping at the top level, got "
                            f"{type(doc).__name__}")
    unknown = sorted(set(map(str, doc)) - TOP_KEYS)
    if unknown:
        raise _err(src, unknown[0], f"unknown key; allowed keys are {sorted(TOP_KEYS)}")
    for key in REQUIRED_KEYS:
        if key not in doc:
            raise _err(src, key, "missing (required)")
    if not isinstance(doc["name"], str):
        raise _err(src, "name", f"expected a string, got {doc['name']!r}")
    case_name = _case(src, doc["case"])
    dyn_name = _resolve(src, doc["dynamics"], "dynamics")
    if dyn_name == DYR_DYNAMICS:
        if not isinstance(case_name, CaseSpec) or case_name.dyr is None:
            raise _err(src, "dynamics", "'dyr' takes the case's dyr file: the case must be "
                       "{raw: FILE, dyr: FILE}")
        dyn_name = case_name.dyr
    try:
        case = load_case(case_name)
    except CaseError as exc:
        raise _err(src, "case", str(exc)) from exc
    try:
        resolve_dynamics_path(dyn_name)
    except DynamicsError as exc:
        raise _err(src, "dynamics", str(exc)) from exc

    def choice(key: str, options: tuple[str, ...], default: str) -> str:
        v = doc.get(key, default)
        if v not in options:
            raise _err(src, key, f"expected one of {list(options)}, got {v!r}")
        return str(v)

    from_dyr = Path(dyn_name).suffix.lower() == ".dyr"
    machine_model = choice("machine_model", MACHINE_MODELS, "genrou" if from_dyr else "two_axis")
    if (machine_model == "genrou") != from_dyr:
        raise _err(src, "machine_model", "genrou goes with a dyr file's dynamics, and a dyr "
                   f"file's dynamics with genrou (got {machine_model!r} with {dyn_name!r})")
    exciter_input = choice("exciter_input", EXCITER_INPUTS, "avr_summing")
    load_model = _load_model(src, doc.get("load_model", {"kind": "impedance"}))
    load_scale = _number(src, "load_scale", doc.get("load_scale", 1.0))
    h = _number(src, "h", doc["h"])
    dt = _number(src, "dt_control", doc["dt_control"])
    t_end = _number(src, "t_end", doc["t_end"])
    if not _is_multiple(dt, h):
        raise _err(src, "dt_control", f"must be an integer multiple of h = {h}, got {dt}")
    if not _is_multiple(t_end, dt):
        raise _err(src, "t_end", f"must be an integer multiple of dt_control = {dt}, got {t_end}")
    controllers = _controllers(src, doc.get("controllers", {"default": "none"}), case.n_gen)
    events = _events(src, doc.get("events", []) or [], case, t_end)
    solver = doc.get("solver", {}) or {}
    if not isinstance(solver, dict):
        raise _err(src, "solver", "expected a mapping")
    for k, v in solver.items():
        if k not in SOLVER_KEYS:
            raise _err(src, f"solver.{k}", f"unknown key; allowed {sorted(SOLVER_KEYS)}")
        if k == "linear":
            if v not in LU_BACKENDS:
                raise _err(src, "solver.linear", f"expected one of {list(LU_BACKENDS)}")
            continue
        if isinstance(v, bool) or not isinstance(v, SOLVER_KEYS[k]) or v <= 0:
            raise _err(src, f"solver.{k}", f"expected a positive {SOLVER_KEYS[k][0].__name__}")
    runtime = doc.get("runtime", {}) or {}
    if not isinstance(runtime, dict):
        raise _err(src, "runtime", f"expected a mapping, got {type(runtime).__name__}")
    try:
        measurement = parse_measurement_config(doc.get("measurement"), case.n_gen)
    except MeasurementConfigError as exc:
        raise _err(src, "measurement", str(exc)) from exc
    return Scenario(name=doc["name"], case=case_name, dynamics=dyn_name,
                    machine_model=machine_model, exciter_input=exciter_input,
                    load_model=load_model, load_scale=load_scale, h=h, dt_control=dt,
                    t_end=t_end,
                    controllers=controllers, events=events, solver=dict(solver),
                    runtime=runtime, measurement=measurement,
                    description=str(doc.get("description", "")), source=src)


def _load_model(src: Path, lm: object) -> dict:
    if not isinstance(lm, dict) or "kind" not in lm:
        raise _err(src, "load_model", "expected a mapping with 'kind: impedance' or 'kind: zip'")
    if lm["kind"] == "impedance":
        if set(lm) - {"kind"}:
            raise _err(src, "load_model", "kind impedance takes no other keys")
        return {"kind": "impedance"}
    if lm["kind"] != "zip":
        raise _err(src, "load_model.kind", f"expected 'impedance' or 'zip', got {lm['kind']!r}")
    allowed = {"kind", "v_low", *ZIP_KEYS}
    extra = sorted(set(lm) - allowed)
    if extra:
        raise _err(src, f"load_model.{extra[0]}", f"unknown key; allowed {sorted(allowed)}")
    out: dict = {"kind": "zip"}
    for k in ZIP_KEYS:
        out[k] = _number(src, f"load_model.{k}", lm.get(k, 0.0), positive=False)
        if out[k] < 0:
            raise _err(src, f"load_model.{k}", "expected a fraction >= 0")
    for ch in ("p", "q"):
        tot = sum(out[f"{ch}_{z}"] for z in ("z", "i", "p"))
        if abs(tot - 1.0) > 1e-9:
            raise _err(src, "load_model", f"{ch}_z + {ch}_i + {ch}_p must be 1, got {tot}")
    if "v_low" in lm:
        out["v_low"] = _number(src, "load_model.v_low", lm["v_low"])
    return out


def _controllers(src: Path, c: object, n_gen: int) -> dict:
    if not isinstance(c, dict):
        raise _err(src, "controllers", "expected a mapping like {default: aec}")
    out: dict = {}
    for k, v in c.items():
        if k == "settings":
            if not isinstance(v, dict):
                raise _err(src, "controllers.settings", "expected a mapping")
            out["settings"] = v
            continue
        if k == "roles":
            out["roles"] = _roles(src, v)
            continue
        if k != "default":
            try:
                k = MachineId.parse(k).check(n_gen)
            except (ValueError, TypeError, AttributeError):
                raise _err(src, f"controllers.{k}", "expected 'default', 'settings', 'roles' "
                           f"or a machine index 1..{n_gen} (or machine_NN)") from None
        kinds = kind_names()
        if v not in kinds:
            raise _err(src, f"controllers.{k}", f"expected one of {list(kinds)} (the "
                       f"installed controller kinds), got {v!r}")
        out[k] = v
    out.setdefault("default", "none")
    return out


def _roles(src: Path, roles: object) -> dict[str, str]:
    """controllers.roles: {kind: replaces_exciter | beside_exciter}."""
    if not isinstance(roles, dict):
        raise _err(src, "controllers.roles", f"expected a mapping {{kind: one of {list(ROLES)}}}")
    for kind, role in roles.items():
        if role not in ROLES:
            raise _err(src, f"controllers.roles.{kind}", f"expected one of {list(ROLES)}, "
                       f"got {role!r}")
    return {str(k): str(v) for k, v in roles.items()}


def _events(src: Path, evs: object, case, t_end: float) -> list[Event]:
    if not isinstance(evs, list):
        raise _err(src, "events", "expected a list of {t, kind, ...} mappings")
    out = []
    tripped: set[int] = set()  # gen_trip: units already tripped (there is no restore)
    for i, e in enumerate(evs):
        key = f"events[{i}]"
        if not isinstance(e, dict):
            raise _err(src, key, "expected a mapping {t, kind, ...}")
        kind = e.get("kind")
        if kind not in EVENT_FIELDS:
            raise _err(src, f"{key}.kind", f"expected one of {sorted(EVENT_FIELDS)}, got {kind!r}")
        if "t" not in e:
            raise _err(src, f"{key}.t", "missing (event time, s)")
        t = _number(src, f"{key}.t", e["t"])
        if not 0.0 < t <= t_end:
            raise _err(src, f"{key}.t", f"event time {t} outside the horizon (0, {t_end}]")
        fields = EVENT_FIELDS[kind]
        params = {}
        for k, v in e.items():
            if k in ("t", "kind"):
                continue
            if k not in fields:
                raise _err(src, f"{key}.{k}", f"unknown key for {kind}; allowed "
                           f"{['t', 'kind', *fields]}")
            if isinstance(v, bool) or not isinstance(v, fields[k]):
                raise _err(src, f"{key}.{k}", f"expected {fields[k][0].__name__}, got {v!r}")
            params[k] = v
        for k in REQUIRED_FIELDS[kind]:
            if k not in params:
                raise _err(src, f"{key}.{k}", f"missing (required for {kind})")
        for k in ("bus", "from_bus", "to_bus"):
            if k in params and not case.has_bus(params[k]):
                raise _err(src, f"{key}.{k}", f"bus {params[k]} does not exist in case "
                           f"{case.name}")
        if kind in ("line_outage", "line_restore"):
            try:
                branch_row(case, params["from_bus"], params["to_bus"], params.get("circuit", 1))
            except ValueError as exc:
                raise _err(src, key, str(exc)) from exc
        if kind == "gen_trip":
            params["machine"] = _trip_machine(src, key, params["machine"], case, tripped)
        if kind == "load_shed" and not 0.0 < params["fraction"] <= 1.0:
            raise _err(src, f"{key}.fraction", f"expected 0 < fraction <= 1, got "
                       f"{params['fraction']}")
        if kind == "bus_fault":
            r, x = params.get("r", 0.0), params.get("x", 1e-4)
            if r < 0 or (r == 0 and x == 0):
                raise _err(src, key, "fault impedance r + jx must be nonzero with r >= 0")
        out.append(Event(t=t, kind=kind, params=params))
    out.sort(key=lambda ev: ev.t)  # stable: same-time events keep file order
    return out


def _trip_machine(src: Path, key: str, value: object, case, tripped: set[int]) -> int:
    """A gen_trip's machine as its 1-based index: 1..number of in-service units, each tripped
    once, and never every unit (nothing would be left to hold the network's voltages)."""
    n_units = int((case.gen["GEN_STATUS"] > 0).sum())
    try:
        j = int(MachineId.parse(value).check(n_units))
    except (ValueError, TypeError, AttributeError):
        raise _err(src, f"{key}.machine", f"expected a machine index 1..{n_units} (or "
                   f"machine_NN), got {value!r}") from None
    if j in tripped:
        raise _err(src, f"{key}.machine", f"machine {j} is tripped twice (there is no "
                   f"gen_restore)")
    tripped.add(j)
    if len(tripped) == n_units:
        raise _err(src, key, f"every one of the {n_units} units would be tripped")
    return j


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file (a path, or a name under config/scenarios/)."""
    p = Path(path)
    if not p.is_file():
        cand = scenario_dir() / (p.name if p.suffix else f"{p.name}.yaml")
        if not cand.is_file():
            raise ScenarioError(f"{path}: no such scenario file (also looked at {cand})")
        p = cand
    try:
        doc = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{p}: not valid YAML ({exc})") from exc
    return validate_scenario(doc, p)
