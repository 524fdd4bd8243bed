"""The controllers' public API: a controller of a kind for one machine, from that machine's
own data (the local-information property: nothing of any other machine goes in).

    ctrl = make_controller(kind, local_machine_params(scenario, j), settings, dt)

The kinds (aec, rnc, none and the installed packages') come from aec_node.kinds.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from spm_sim.dynamics import case_machine_data, nominal_params
from spm_sim.interface import MachineId
from spm_sim.scenario import Scenario
from spm_sim.simulator import unit_field_limits

from . import kinds
from .base import LocalController, LocalMachineParams
from .settings import ControllerSettings, section_defaults, settings_from_dict


def local_machine_params(scenario: Scenario, machine: MachineId) -> LocalMachineParams:
    """A machine's own nominal parameters (system base) as its controller knows them: the
    scenario's dynamics row, as the scenario's machine model uses it, and the floor and
    ceiling of its field voltage from its own exciter's data. Every path that builds a
    controller (launcher, composed mode, ``ros2 run`` nodes, the offline loop) takes them
    from here."""
    data = case_machine_data(scenario.case, scenario.dynamics)
    machine.check(len(data))
    e_fd_min, e_fd_max = unit_field_limits(scenario.case, scenario.dynamics,
                                           scenario.machine_model,
                                           scenario.load_scale)[machine.position]
    return replace(LocalMachineParams.from_object(
        nominal_params(data, machine.position, scenario.machine_model)),
        e_fd_min=e_fd_min, e_fd_max=e_fd_max)


def make_controller(kind: str, params: LocalMachineParams | dict[str, Any],
                    settings: dict[str, Any] | ControllerSettings | None, dt: float
                    ) -> LocalController:
    """A controller of the given kind (aec_node.kinds: 'aec', 'rnc', 'none' or an installed
    package's); settings override defaults. UnknownKindError (a ValueError) lists the
    installed kinds."""
    if kind not in kinds.kind_names():
        raise kinds.unknown_kind(kind)
    cls = kinds.controller_class(kind)
    if not issubclass(cls, LocalController):
        raise kinds.ControllerKindError(f"controller kind {kind}: {cls.__name__} does not "
                                        "subclass aec_node.base.ControllerKind")
    s = settings_from_dict(settings)
    if s.kind != kind:
        sections = dict(s.sections)
        if kind not in sections and kinds.settings_schema(kind) is not None:
            sections.update(settings_from_dict(
                {"kind": kind, **section_defaults(kind)}).sections)
        s = replace(s, kind=kind, sections=sections)
    p = params if isinstance(params, LocalMachineParams) else LocalMachineParams.from_dict(
        params, ignore_unknown=True)
    return cls(p, s, dt)
