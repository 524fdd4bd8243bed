"""Disturbances applied to the network at given times, any combination:

  line_outage   {t, from_bus, to_bus, circuit=1}  branch out of service
  line_restore  {t, from_bus, to_bus, circuit=1}  branch back in service
  bus_fault     {t, bus, r=0.0, x=1e-4}           three-phase fault: shunt 1/(r + jx) at the bus
                                                  (ANDES Fault defaults: xf = 1e-4, rf = 0)
  fault_clear   {t, bus}                          removes the fault shunt at the bus
  load_shed     {t, bus, fraction}                drops that fraction of the bus's present load
  gen_trip      {t, machine}                      opens the unit's breaker: machine is its
                                                  1-based index (or "machine_NN"), as everywhere
                                                  outside the numerics (spm_sim.interface)
`circuit` counts the parallel branches between the two buses in table order (1-based).

A tripped unit (SPMModel.trip) injects no current into the network (its stator current is
zero) and its states are frozen at their values at the trip, exciter states included (ANDES's
semantics for a device toggled off: its differential equations are multiplied by u = 0).
Its rows of the DAE then read dx/dt = 0 and it drops out of the network equations, so the rest
of the system is exactly the network without that injection. There is no gen_restore: closing
the breaker again would need a synchronizing check (the frozen rotor angle is out of phase with
the drifting network by then), which the model does not have.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from spm_sim.case import Case
from spm_sim.interface import MachineId
from spm_sim.loads import LoadModel
from spm_sim.network import NetworkState
from spm_sim.trajectory import EventRecord

EVENT_FIELDS: dict[str, dict[str, tuple[type, ...]]] = {
    # kind: {field: accepted types}; "t" and "kind" are common
    "line_outage": {"from_bus": (int,), "to_bus": (int,), "circuit": (int,)},
    "line_restore": {"from_bus": (int,), "to_bus": (int,), "circuit": (int,)},
    "bus_fault": {"bus": (int,), "r": (int, float), "x": (int, float)},
    "fault_clear": {"bus": (int,)},
    "load_shed": {"bus": (int,), "fraction": (int, float)},
    "gen_trip": {"machine": (int, str)},
}
REQUIRED_FIELDS = {
    "line_outage": ("from_bus", "to_bus"),
    "line_restore": ("from_bus", "to_bus"),
    "bus_fault": ("bus",),
    "fault_clear": ("bus",),
    "load_shed": ("bus", "fraction"),
    "gen_trip": ("machine",),
}
FAULT_R_DEFAULT = 0.0
FAULT_X_DEFAULT = 1.0e-4


@dataclass(frozen=True)
class Event:
    t: float
    kind: str
    params: dict = field(default_factory=dict)

    def describe(self) -> str:
        args = ", ".join(f"{k}={v}" for k, v in self.params.items())
        return f"{self.kind}({args}) at t={self.t:g} s"


def branch_row(case: Case, from_bus: int, to_bus: int, circuit: int = 1) -> int:
    rows = case.find_branches(from_bus, to_bus)
    if len(rows) < circuit or circuit < 1:
        raise ValueError(f"no branch {from_bus}-{to_bus} circuit {circuit} in case {case.name} "
                         f"({len(rows)} found)")
    return int(rows[circuit - 1])


def apply_event(ev: Event, case: Case, net: NetworkState, loads: LoadModel,
                trip: Callable[[int], None] | None = None) -> None:
    """Change the network/loads as the event says (the caller rebuilds Ybus and re-solves);
    gen_trip calls trip(0-based machine position) (the simulator's: SPMModel.trip)."""
    p = ev.params
    if ev.kind == "gen_trip":
        if trip is None:
            raise ValueError("gen_trip needs the simulator's trip of a unit")
        trip(MachineId.parse(p["machine"]).position)
    elif ev.kind in ("line_outage", "line_restore"):
        row = branch_row(case, p["from_bus"], p["to_bus"], p.get("circuit", 1))
        net.set_branch(row, ev.kind == "line_restore")
    elif ev.kind == "bus_fault":
        net.add_fault(case.bus_index[p["bus"]], float(p.get("r", FAULT_R_DEFAULT)),
                      float(p.get("x", FAULT_X_DEFAULT)))
    elif ev.kind == "fault_clear":
        net.clear_fault(case.bus_index[p["bus"]])
    elif ev.kind == "load_shed":
        loads.shed(case.bus_index[p["bus"]], float(p["fraction"]))
        net.load_shunt = loads.shunt()
    else:
        raise ValueError(f"unknown event kind '{ev.kind}'")


def event_record(t: float, ev: Event, machine_buses=None) -> EventRecord:
    """The record of an applied event (spm_msgs/ScenarioEvent's fields): value = the fault
    impedance magnitude |r + jx|, the shed fraction, or (gen_trip) the tripped unit's 1-based
    index with bus = its bus (machine_buses: each machine's bus number, 0 if not given); NaN
    for line events."""
    p = ev.params
    if ev.kind == "gen_trip":
        j = MachineId.parse(p["machine"])
        bus = int(machine_buses[j.position]) if machine_buses is not None else 0
        return EventRecord(t=float(t), kind=ev.kind, bus=bus, from_bus=0, to_bus=0,
                           value=float(j), description=ev.describe())
    if ev.kind == "bus_fault":
        value = math.hypot(p.get("r", FAULT_R_DEFAULT), p.get("x", FAULT_X_DEFAULT))
    else:
        value = float(p.get("fraction", math.nan))
    return EventRecord(t=float(t), kind=ev.kind, bus=int(p.get("bus", 0)),
                       from_bus=int(p.get("from_bus", 0)), to_bus=int(p.get("to_bus", 0)),
                       value=value, description=ev.describe())
