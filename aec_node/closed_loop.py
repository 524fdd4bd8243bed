"""The closed loop in one process without ROS: the reference the ROS runtime must reproduce.

Same controller code, same parameters, same sampling rule as the nodes: at sample k every
controller gets its own machine's measurement (and nothing else), the simulator holds the m
answers over the next control period (spm_sim.simulator.run, the project's one loop). The
measurements pass through the scenario's sensors (spm_sim.sensors.MeasurementModel, the
same call the simulator node makes before publishing); a machine whose sample is dropped
gets no update and its input follows the missing-command policy (runtime.missing_command,
default hold), as in the ROS run.

    trajectory = run_closed_loop(scenario, "config/controllers.yaml")      # as the launcher
    bank = ControllerBank.build(scenario, {"aec": {"c1": 2}}, record=True)  # or by hand
    trajectory = spm_sim.simulator.run(scenario, bank, bank.label)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from aec_node.base import LocalController, LocalMachineParams
from aec_node.controllers import local_machine_params, make_controller
from aec_node.kinds import kind_label, plant_scenario
from aec_node.settings import ControllerSettings, read_parameters_file, settings_for_node
from spm_sim.dynamics import case_machine_data
from spm_sim.interface import MachineId
from spm_sim.measurement import MeasurementSet
from spm_sim.scenario import Scenario
from spm_sim.sensors import MeasurementModel, undelivered_input
from spm_sim.simulator import run
from spm_sim.trajectory import Trajectory

Settings = (str | Path | dict[str, Any] | ControllerSettings | None
            | Callable[[MachineId], dict[str, Any] | ControllerSettings])


def per_machine_settings(settings: Settings) -> Callable[[MachineId], Any]:
    """machine -> its settings: its section of a ROS parameters file (given as a path; the
    file is read once), what a callable gives for it, else the given settings for every
    machine."""
    if isinstance(settings, str | Path):
        document = read_parameters_file(settings)
        return lambda machine: settings_for_node(document, machine.controller_node)
    if callable(settings):
        return settings
    return lambda _machine: settings


class ControllerBank:
    """Callable meas -> u over all machines, each controller seeing only its own machine.
    With record=True it keeps every sample's status (None: no sample delivered) and
    diagnostics per machine."""

    def __init__(self, controllers: list[LocalController], record: bool = False,
                 sensors: MeasurementModel | None = None, missing_command: str = "hold"
                 ) -> None:
        self.controllers = controllers
        self.record = record
        self.sensors = sensors
        self.missing_command = missing_command
        self.u = np.zeros(len(controllers))
        self.statuses: list[list[int | None]] = [[] for _ in controllers]
        self.diagnostics: list[list[dict[str, Any]]] = [[] for _ in controllers]

    @classmethod
    def build(cls, scenario: Scenario, settings: Settings = None,
              kinds: Sequence[str] | None = None,
              params_of: Callable[[MachineId], LocalMachineParams] | None = None,
              record: bool = False) -> ControllerBank:
        """One controller per machine, configured as the launcher configures the nodes:
        kind from ``kinds`` (else the scenario's), settings per machine, the machine's own
        nominal parameters (``params_of``, default local_machine_params); the scenario's
        sensors and missing-command policy."""
        params_of = params_of or (lambda machine: local_machine_params(scenario, machine))
        settings_of = per_machine_settings(settings)
        controllers = []
        for machine in MachineId.all(len(kinds) if kinds else _machine_count(scenario)):
            kind = kinds[machine.position] if kinds else scenario.controller_kind(
                machine.position)
            controllers.append(make_controller(kind, params_of(machine),
                                               settings_of(machine),
                                               scenario.dt_control))
        return cls(controllers, record, MeasurementModel.from_scenario(scenario),
                   str(scenario.runtime.get("missing_command", "hold")))

    @property
    def label(self) -> str:
        """The controller kind of every machine, or "mixed"."""
        return kind_label([c.kind for c in self.controllers])

    def __call__(self, meas: MeasurementSet) -> np.ndarray:
        """meas: the plant's true values; with sensors, turned into the published sample."""
        delivered = np.ones(len(self.controllers), dtype=bool)
        if self.sensors is not None:
            sample = self.sensors.apply(meas)
            meas, delivered = sample.measurements, sample.delivered
        for j, ctrl in enumerate(self.controllers):
            status = None  # no sample delivered: no answer
            if delivered[j]:
                self.u[j], status = ctrl.update(meas.local(j))
            else:
                self.u[j] = undelivered_input(float(self.u[j]), self.missing_command)
            if self.record:  # one entry per sample and machine, answered or not
                self.statuses[j].append(status)
                self.diagnostics[j].append(ctrl.diagnostics())
        return self.u.copy()

    def estimates(self, j: int) -> np.ndarray:
        """(samples, 5) AEC estimates of machine j (0-based) over a recorded run."""
        return np.array([d["estimates"] for d in self.diagnostics[j]])


def _machine_count(scenario: Scenario) -> int:
    return len(case_machine_data(scenario.case, scenario.dynamics))


def run_closed_loop(scenario: Scenario, settings: Settings = None,
                    kinds: Sequence[str] | None = None) -> Trajectory:
    """The scenario with a controller per machine (see ControllerBank.build), offline; kinds
    (position order) replace the scenario's, for the plant too (which also learns each kind's
    role: aec_node.kinds.plant_scenario)."""
    if kinds:
        scenario = scenario.with_controller_kinds(kinds)
    scenario = plant_scenario(scenario)
    bank = ControllerBank.build(scenario, settings)
    return run(scenario, bank, bank.label)
