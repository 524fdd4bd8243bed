"""The evaluation report's small-signal section: each run's closed loop linearized at the
scenario's operating point before its first event (aec_node.small_signal, the continuous
law; method and oracles in docs/small_signal.md).

For every configuration of a scenario (reading, AEC setting, kind, as in the evaluation's
runs): the largest real part of a non-zero eigenvalue and how many are positive, the
least-damped electromechanical mode (f, ζ, the machine that takes most part) and the
slowest-decaying one (largest Re λ). Scenarios on the same case and machine data start from
the same power flow (S1-S3): their operating points are one, computed once.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, replace
from pathlib import Path

from aec_node import small_signal as closed
from aec_node.closed_loop import ControllerBank
from aec_node.kinds import plant_scenario
from aec_node.settings import ControllerSettings, load_parameters_file
from spm_analysis.matrix import Configuration, Evaluation, RunRecord
from spm_sim.case import CaseSpec
from spm_sim.interface import MachineId
from spm_sim.paths import config_dir
from spm_sim.scenario import load_scenario
from spm_sim.simulator import Simulator
from spm_sim.small_signal import linearize

LOG = logging.getLogger(__name__)
# Electromechanical modes counted from this frequency up (the band of the damping analysis,
# spm_analysis/damping.py: 0.1-3 Hz): a slow pair near zero (e.g. the RNC's angle drift,
# periods of hours) is a drift, not an oscillation; max Re λ still shows it.
EM_MIN_FREQ_HZ = 0.1


@dataclass(frozen=True)
class EquilibriumModes:
    max_re: float  # largest Re λ of a non-zero eigenvalue, 1/s
    n_unstable: int  # eigenvalues with Re λ > 0
    least_freq_hz: float  # least-damped electromechanical mode
    least_zeta: float
    least_machine: str  # "machine (bus)" with the largest participation
    slowest_re: float  # the electromechanical mode with the largest Re λ
    slowest_freq_hz: float


def with_theta_star(settings: ControllerSettings) -> ControllerSettings:
    """The same setting with every estimate started at ϑ* (nominal, no scaling): the values
    the derivation of (16)-(18) treats as the true ones."""
    return replace(settings, aec=replace(settings.aec, initial_estimates="nominal",
                                         nominal_scale=(1.0,) * 5))


@functools.cache
def _modes(case: str | CaseSpec, dynamics: str, machine_model: str, exciter_input: str, kind: str,
           params: str, scenario: str, theta_star: bool) -> EquilibriumModes:
    sc = plant_scenario(load_scenario(scenario).with_(exciter_input=exciter_input,
                                                      controllers={"default": kind}))
    sim = Simulator(sc)

    def settings_of(machine: MachineId) -> ControllerSettings:
        own = load_parameters_file(params, node_name=machine.controller_node)
        return with_theta_star(own) if theta_star else own

    meas = sim.measurements()
    controllers = ControllerBank.build(sc, settings_of).controllers
    for j, ctrl in enumerate(controllers):
        if ctrl.needs_equilibrium and ctrl.equilibrium is None:
            ctrl.capture_equilibrium(meas.local(j))
    loop = closed.closed_loop(sim, linearize(sim), controllers)
    result = closed.analyze(loop, sampled=False).continuous
    nonzero = [m.eigenvalue.real for m in result.modes if m.kind != "zero"]
    em = [m for m in result.oscillatory(electromechanical_only=True)
          if m.freq_hz >= EM_MIN_FREQ_HZ]
    least = em[0]
    slowest = max(em, key=lambda m: m.eigenvalue.real)
    top = least.top_participants[0] if least.top_participants else None
    return EquilibriumModes(
        max_re=max(nonzero), n_unstable=sum(x > 0.0 for x in nonzero),
        least_freq_hz=least.freq_hz, least_zeta=least.damping_ratio,
        least_machine=f"{top['machine']} ({top['bus']})" if top else "",
        slowest_re=slowest.eigenvalue.real, slowest_freq_hz=slowest.freq_hz)


def equilibrium_modes(scenario: str | Path, config: Configuration, theta_star: bool = False
                      ) -> EquilibriumModes:
    """The configuration's closed loop at the scenario's operating point (cached per case,
    machine data, plant and controllers: the events do not enter); theta_star: with the
    AEC's estimates started at ϑ* (with_theta_star)."""
    sc = load_scenario(scenario)
    exciter_input = config.exciter_input or sc.exciter_input
    params = config.params_file or config_dir() / "controllers.yaml"
    return _modes(sc.case, str(sc.dynamics), sc.machine_model, exciter_input,
                  config.kind, str(params), str(scenario), theta_star)


def _row(record: RunRecord) -> str:
    m = equilibrium_modes(record.scenario, record.config)
    verdict = f"**{m.n_unstable} unstable**" if m.n_unstable else "stable"
    return (f"| {record.config.label} | {m.max_re:+.3f} ({verdict}) | {m.least_freq_hz:.3f} Hz, "
            f"ζ = {m.least_zeta:.4f}, {m.least_machine} | {m.slowest_re:+.3f} at "
            f"{m.slowest_freq_hz:.2f} Hz |")


def small_signal_lines(ev: Evaluation, scenario: str) -> list[str]:
    """The scenario's small-signal table (a ScenarioSection of spm_analysis.evaluate)."""
    records = [r for r in ev.records if r.scenario_name == scenario]
    if not records:
        return []
    LOG.info("small-signal analysis of %s: %d configurations", scenario, len(records))
    lines = ["#### Small-signal stability at the operating point before the first event", "",
             "Each run's closed loop linearized at the power-flow equilibrium (continuous law; "
             "`spm_aec eig`, docs/small_signal.md). Electromechanical modes: oscillatory, "
             "rotor angles and speeds at least half of the participation, 0.1 Hz and above.", "",
             "| run | max Re λ, 1/s | least-damped electromechanical mode, machine (bus) | "
             "slowest electromechanical decay: Re λ, 1/s |", "|---|---|---|---|"]
    lines += [_row(r) for r in records]
    return [*lines, ""]
