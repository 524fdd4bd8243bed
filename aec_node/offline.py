"""The closed loop in one process without ROS: the reference the ROS runtime must reproduce.

Same controller code, same parameters file, same sampling rule as the nodes: at sample k
every controller gets its own machine's measurement, the simulator holds the m answers over
the next control period.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from aec_node.controllers import LocalController, LocalMachineParams, make_controller
from aec_node.settings import load_parameters_file
from spm_sim import topics
from spm_sim.measurement import MeasurementSet
from spm_sim.results import Results
from spm_sim.scenario import Scenario
from spm_sim.simulator import Simulator, run


def node_name(machine_index: int) -> str:
    """Fully qualified name of machine j's controller node (its params-file section)."""
    return f"{topics.machine_namespace(machine_index)}/controller"


def build_controllers(scenario: Scenario, params_file: str | Path,
                      kinds: list[str] | None = None) -> list[LocalController]:
    """One controller per machine, configured as the launcher configures the nodes."""
    sim = Simulator(scenario)
    out = []
    for j in range(sim.n_machines):
        settings = load_parameters_file(params_file, node_name=node_name(j + 1))
        kind = kinds[j] if kinds else scenario.controller_kind(j)
        params = LocalMachineParams.from_object(sim.machine_params(j))
        out.append(make_controller(kind, params, settings, scenario.dt_control))
    return out


class ControllerBank:
    """Callable meas -> u over all machines, each controller seeing only its own machine."""

    def __init__(self, controllers: list[LocalController]) -> None:
        self.controllers = controllers

    def __call__(self, meas: MeasurementSet) -> np.ndarray:
        return np.array([c.update(meas.local(j))[0] for j, c in enumerate(self.controllers)])


def run_closed_loop(scenario: Scenario, params_file: str | Path,
                    kinds: list[str] | None = None) -> Results:
    return run(scenario, ControllerBank(build_controllers(scenario, params_file, kinds)))
