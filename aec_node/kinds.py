"""The one place for controller kinds: which exist, their classes, settings schemas and roles.

A controller kind is a class implementing the protocol of ``aec_node.base.ControllerKind``
(docs/writing_a_controller.md), registered under a name as an entry point of group
``spm_aec.controllers`` (``importlib.metadata``): an installed package adds a kind by
declaring one, e.g. in its pyproject.toml

    [project.entry-points."spm_aec.controllers"]
    pss = "spm_pss:SpeedPss"

The project's own kinds are registered the same way in setup.py (aec, rnc, none). An install
whose metadata predates that (an editable install not refreshed since) does not list them,
so they are also known here (BUILTIN_CLASSES) and always present; a package cannot take
their names. Everything that builds a controller or validates a kind name goes through this
module: the scenario's validation (by name, through spm_sim.controller_kinds, which reads
the same entry points without loading them), ``make_controller`` (the offline loop, the ROS
nodes, composed mode, eig, the screen), the launcher's ``--controller``, evaluate and the
screen's options.

Per-machine assignment (``--controller`` of run, eig): ``KIND`` for every machine, or
``DEFAULT,M=KIND,A-B=KIND,...`` (M a machine index 1..m or machine_NN, A-B a range).
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import logging
import re
import sys
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path

from spm_sim import controller_kinds as names
from spm_sim.controller_kinds import (
    BESIDE_EXCITER,
    BUILTIN_KINDS,
    ENTRY_POINT_GROUP,
    REPLACES_EXCITER,
    installed_entry_points,
    kind_names,
)
from spm_sim.interface import MachineId
from spm_sim.scenario import Scenario

LOG = logging.getLogger(__name__)

BUILTIN_CLASSES = {
    "aec": "aec_node.aec:AdaptiveExcitationController",
    "rnc": "aec_node.rnc:FeedbackLinearizingController",
    "none": "aec_node.base:NoController",
}
assert tuple(BUILTIN_CLASSES) == BUILTIN_KINDS
# names a kind cannot take: the parameters file's groups (aec_node.settings), the scenario's
# controllers keys, the label of a run of several kinds
RESERVED_NAMES = ("kind", "estimator", "ekf", "guard", "equilibrium", "machine", "default",
                  "settings", "roles", "mixed", "base", "plugin", "limit")
NAME_PATTERN = re.compile(r"[a-z][a-z0-9_]*")
__all__ = ["ENTRY_POINT_GROUP", "ControllerKindError", "UnknownKindError", "assignment",
           "assignment_kinds",
           "controller_class", "kind_label", "kind_names", "plant_scenario", "refresh",
           "replaces_exciter", "settings_schema", "source_files", "unknown_kind"]


class ControllerKindError(ValueError):
    """An installed kind that cannot be used (does not load, or breaks the protocol)."""


class UnknownKindError(ValueError):
    """A kind name no installed package gives; the message lists the installed ones."""


def unknown_kind(name: object) -> UnknownKindError:
    return UnknownKindError(
        f"unknown controller kind {name!r}; installed: {', '.join(kind_names())} (entry "
        f"points of group {ENTRY_POINT_GROUP}; docs/writing_a_controller.md)")


def _entry_point(name: str) -> metadata.EntryPoint:
    if name in BUILTIN_CLASSES:
        installed = installed_entry_points().get(name)
        if installed is not None and installed.value != BUILTIN_CLASSES[name]:
            LOG.warning("controller kind %s: the built-in class is used, not %s (%s)", name,
                        installed.value, _distribution(installed))
        return metadata.EntryPoint(name, BUILTIN_CLASSES[name], ENTRY_POINT_GROUP)
    installed = installed_entry_points().get(name)
    if installed is None:
        raise unknown_kind(name)
    return installed


def _distribution(ep: metadata.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    return f"from {dist.name} {dist.version}" if dist is not None else "built in"


@functools.cache
def controller_class(name: str) -> type:
    """The class of kind ``name``, loaded once and checked against the protocol (names,
    settings schema, role; that it subclasses aec_node.base.LocalController is checked by
    make_controller, which imports the base class)."""
    ep = _entry_point(name)
    if name in RESERVED_NAMES or not NAME_PATTERN.fullmatch(name):
        raise ControllerKindError(f"controller kind {name!r} ({ep.value}, {_distribution(ep)}):"
                                  f" a kind's name is lower case letters, digits and _, not "
                                  f"one of {RESERVED_NAMES}")
    try:
        cls = ep.load()
    except Exception as exc:  # an installed package's import error: say whose
        raise ControllerKindError(f"controller kind {name} ({ep.value}, {_distribution(ep)}) "
                                  f"does not load: {type(exc).__name__}: {exc}") from exc
    where = f"controller kind {name} ({ep.value}, {_distribution(ep)})"
    if not inspect.isclass(cls):
        raise ControllerKindError(f"{where}: the entry point must name a class")
    if getattr(cls, "kind", None) != name:
        raise ControllerKindError(f"{where}: its class attribute kind is "
                                  f"{getattr(cls, 'kind', None)!r}, not the entry point's "
                                  f"name {name!r}")
    if not isinstance(getattr(cls, "replaces_exciter", None), bool):
        raise ControllerKindError(f"{where}: class attribute replaces_exciter must be True "
                                  "or False")
    schema = getattr(cls, "settings_schema", None)
    if schema is not None:
        if not (inspect.isclass(schema) and dataclasses.is_dataclass(schema)):
            raise ControllerKindError(f"{where}: settings_schema must be a dataclass")
        names = {f.name for f in dataclasses.fields(schema)}
        if "u_max" not in names:
            raise ControllerKindError(f"{where}: settings_schema {schema.__name__} needs a "
                                      "field u_max (the output limit, pu; 0 = none)")
        missing = [f.name for f in dataclasses.fields(schema)
                   if f.default is dataclasses.MISSING
                   and f.default_factory is dataclasses.MISSING]
        if missing:
            raise ControllerKindError(f"{where}: settings_schema fields without a default: "
                                      f"{missing}")
    elif name not in BUILTIN_KINDS:
        raise ControllerKindError(f"{where}: settings_schema (a dataclass with u_max) is "
                                  "required")
    return cls


def refresh() -> None:
    """Read the installed distributions again and forget the loaded classes (after a
    package was installed or removed in a running process)."""
    names.refresh()
    controller_class.cache_clear()


def settings_schema(name: str) -> type | None:
    """The dataclass of kind ``name``'s section of the parameters file (None: the built-in
    kinds, whose sections are aec_node.settings' own groups)."""
    if name in BUILTIN_KINDS:
        return None
    return controller_class(name).settings_schema


def replaces_exciter(name: str) -> bool:
    return bool(controller_class(name).replaces_exciter)


def source_files(name: str) -> list[Path]:
    """The file of the module that defines kind ``name`` (a plug-in's code, for the
    screen's result keys); empty for the built-in kinds (aec_node as a whole)."""
    if name in BUILTIN_KINDS:
        return []
    module = sys.modules.get(controller_class(name).__module__)
    path = getattr(module, "__file__", None)
    return [Path(path)] if path else []


def plant_scenario(scenario: Scenario) -> Scenario:
    """The scenario with the role of every kind it uses (controllers.roles) taken from the
    kinds' classes, for the plant (exciter_input controller_es); kind names are checked."""
    used = sorted({str(v) for k, v in scenario.controllers.items()
                   if k not in ("settings", "roles")})
    roles = {kind: REPLACES_EXCITER if replaces_exciter(kind) else BESIDE_EXCITER
             for kind in used}
    if scenario.controllers.get("roles") == roles:
        return scenario
    return scenario.with_(controllers={**scenario.controllers, "roles": roles})


def assignment(text: str, n_machines: int) -> list[str]:
    """Every machine's kind (position order) from ``KIND`` or ``DEFAULT,M=KIND,A-B=KIND``;
    ValueError naming the part that is wrong, UnknownKindError for a name."""
    parts = [p.strip() for p in str(text).split(",")]
    if not parts or not all(parts):
        raise ValueError(f"controller assignment {text!r}: expected KIND or "
                         "DEFAULT,M=KIND,A-B=KIND,... (empty part)")
    default, *rest = parts
    if "=" in default:
        raise ValueError(f"controller assignment {text!r}: the first part is the default "
                         "kind (no '=')")
    kinds = [default] * n_machines
    for part in rest:
        where, sep, kind = part.partition("=")
        if not sep:
            raise ValueError(f"controller assignment {text!r}: {part!r} is not M=KIND")
        for machine in _machines(where.strip(), n_machines, text):
            kinds[machine.position] = kind.strip()
    for kind in dict.fromkeys(kinds):
        if kind not in kind_names():
            raise unknown_kind(kind)
    return kinds


def assignment_kinds(text: str) -> list[str]:
    """The distinct kinds an assignment names, default first (no machine count needed)."""
    default, *rest = (p.strip() for p in str(text).split(","))
    return list(dict.fromkeys([default, *(p.partition("=")[2].strip() for p in rest)]))


def _machines(where: str, n: int, text: str) -> list[MachineId]:
    try:
        if "-" in where and not where.startswith("machine_"):
            lo, hi = (MachineId.parse(x.strip()).check(n) for x in where.split("-", 1))
            if int(hi) < int(lo):
                raise ValueError
            return [MachineId(j) for j in range(int(lo), int(hi) + 1)]
        return [MachineId.parse(where).check(n)]
    except (ValueError, TypeError, AttributeError):
        raise ValueError(f"controller assignment {text!r}: {where!r} is not a machine index "
                         f"1..{n}, machine_NN or a range A-B") from None


def kind_label(kinds: Sequence[str]) -> str:
    """One kind's name, or "mixed"."""
    distinct = sorted(set(kinds))
    return distinct[0] if len(distinct) == 1 else "mixed"
