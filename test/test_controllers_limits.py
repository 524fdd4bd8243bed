"""The controllers' output limits (aec_node.base.OutputLimit, settings.limit) against hand
computations, the units' field-voltage limits from their exciter data, and the AEC's
anti-windup while u is at a limit."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from aec_node.base import Equilibrium, LocalMachineParams, OutputLimit
from aec_node.controllers import local_machine_params, make_controller
from aec_node.settings import LimitSettings, settings_from_dict
from spm_sim.exciters import field_voltage_limits
from spm_sim.interface import MachineId
from spm_sim.measurement import LocalMeasurement
from spm_sim.scenario import load_scenario
from spm_sim.simulator import Simulator

EQ = Equilibrium(v_t=1.0, delta_rel=0.5, v_d=-0.48, v_q=0.88, p_e=1.0, q_e=0.2,
                 e_q_prime=1.1, e_d_prime=0.0, i_d=0.3, i_q=0.9, e_fd=1.74)
PARAMS = LocalMachineParams(e_fd_min=-4.53, e_fd_max=5.64)


def _limit(mode: str, **changes: float) -> LimitSettings:
    return LimitSettings(mode=mode, forcing_v_t=0.9, forcing_hold_s=0.5, **changes)


def sample(t: float, v_t: float = 1.0) -> LocalMeasurement:
    return LocalMeasurement(machine_index=1, bus=1, step=round(t / 0.01), t=t, v_t=v_t,
                            delta_rel=0.5, omega=0.0, p_e=1.0, q_e=0.2, e_q_prime=1.1,
                            e_fd=1.74)


def test_symmetric_is_the_band_and_zero_means_none():
    lim = OutputLimit(_limit("symmetric"), 0.1, LocalMachineParams(), "t")
    assert lim.bounds(sample(0.0), EQ) == (-0.1, 0.1)
    assert lim.apply(0.3, sample(0.0), EQ) == 0.1 and lim.apply(-0.3, sample(0.0), EQ) == -0.1
    free = OutputLimit(_limit("symmetric"), 0.0, LocalMachineParams(), "t")
    assert free.apply(7.0, sample(0.0), EQ) == 7.0


def test_ceiling_keeps_e_fd0_plus_u_within_the_units_floor_and_ceiling():
    lim = OutputLimit(_limit("ceiling"), 0.1, PARAMS, "t")
    lo, hi = lim.bounds(sample(0.0), EQ)
    assert lo == pytest.approx(-4.53 - 1.74) and hi == pytest.approx(5.64 - 1.74)
    assert lim.apply(10.0, sample(0.0), EQ) == pytest.approx(3.90)
    assert lim.apply(0.05, sample(0.0), EQ) == 0.05  # u_max plays no part


def test_forcing_opens_the_ceiling_on_a_voltage_dip_and_holds_it():
    lim = OutputLimit(_limit("forcing"), 0.1, PARAMS, "t")
    assert lim.apply(2.0, sample(0.10, v_t=1.0), EQ) == 0.1  # no dip: the band
    assert lim.apply(2.0, sample(0.20, v_t=0.5), EQ) == 2.0  # V_t < 0.9 V_t0: forcing
    assert lim.apply(9.0, sample(0.21, v_t=0.3), EQ) == pytest.approx(5.64 - 1.74)
    assert lim.apply(-2.0, sample(0.22, v_t=0.3), EQ) == -0.1  # the lower bound stays
    # back above 0.9 V_t0 at 0.30 s: the last dip was at 0.22 s, held to 0.72 s
    assert lim.apply(2.0, sample(0.30, v_t=0.95), EQ) == 2.0
    assert lim.apply(2.0, sample(0.72, v_t=1.0), EQ) == 2.0
    assert lim.apply(2.0, sample(0.73, v_t=1.0), EQ) == 0.1 and not lim.forcing
    # the threshold is relative to the equilibrium's V_t (here 1.05 pu: 0.945 pu)
    high = replace(EQ, v_t=1.05)
    lim2 = OutputLimit(_limit("forcing"), 0.1, PARAMS, "t")
    assert lim2.apply(2.0, sample(0.2, v_t=0.95), high) == 0.1
    assert lim2.apply(2.0, sample(0.3, v_t=0.94), high) == 2.0


def test_forcing_gain_asks_for_a_regulators_demand_during_the_dip_only():
    lim = OutputLimit(_limit("forcing", forcing_gain=50.0), 0.1, PARAMS, "t")
    assert lim.apply(0.0, sample(0.10, v_t=1.0), EQ) == 0.0  # no dip: the law's u
    # the dip: at least 50 (1.0 - 0.95) = 2.5, to the ceiling (3.90) when the dip is deep
    assert lim.apply(0.0, sample(0.20, v_t=0.85), EQ) == pytest.approx(5.64 - 1.74)
    assert lim.apply(-1.0, sample(0.30, v_t=0.95), EQ) == pytest.approx(2.5)  # held
    assert lim.apply(3.0, sample(0.31, v_t=0.95), EQ) == 3.0  # the law asks more
    assert lim.apply(0.0, sample(0.40, v_t=1.01), EQ) == 0.0  # above V_t0: no demand
    assert lim.apply(-1.0, sample(1.0, v_t=0.95), EQ) == -0.1  # the hold is over
    with pytest.raises(ValueError, match="forcing_gain"):
        settings_from_dict({"limit": {"mode": "forcing", "forcing_gain": -1.0}})


def test_a_unit_without_field_limits_is_bounded_symmetrically_and_said_so(caplog):
    """A dyr machine with no exciter record has no field-voltage limits: forcing and
    ceiling fall back to |u| <= u_max for it, with a warning naming the controller."""
    for mode in ("forcing", "ceiling"):
        with caplog.at_level("WARNING"):
            lim = OutputLimit(_limit(mode), 0.1, LocalMachineParams(), "machine_15")
        assert lim.mode == "symmetric"
        assert "machine_15: limit.mode " + mode in caplog.text
        assert lim.apply(5.0, sample(0.2, v_t=0.5), EQ) == 0.1  # a deep dip: no forcing
        assert lim.apply(-5.0, sample(0.3), EQ) == -0.1


def test_modes_other_than_symmetric_need_the_measured_e_fd0():
    lim = OutputLimit(_limit("ceiling"), 0.1, PARAMS, "AEC")
    with pytest.raises(ValueError, match="equilibrium's E_fd"):
        lim.bounds(sample(0.0), replace(EQ, e_fd=math.nan))
    with pytest.raises(ValueError, match=r"limit\.mode"):
        settings_from_dict({"limit": {"mode": "clip"}})
    with pytest.raises(ValueError, match="needs the equilibrium's E_fd"):
        settings_from_dict({"limit": {"mode": "forcing"},
                            "equilibrium": {"source": "given", "v_t": 1.0, "delta_rel": 0.5,
                                            "p_e": 1.0, "q_e": 0.2, "e_q_prime": 1.1}})


def test_the_units_field_limits_are_those_of_their_exciter_data():
    sc = load_scenario("s2_fault_bus1")
    sim = Simulator(sc)
    kinds = sim.dyn.exciter
    ac4c = kinds.index("AC4C")
    p = local_machine_params(sc, MachineId.from_position(ac4c))
    assert (p.e_fd_min, p.e_fd_max) == (-4.53, 5.64)  # V_RMIN, V_RMAX of the sample AC4C
    # a DC1C condenser below the saturation's knee A: the zero-V_R rule gives K_E = 0, so the
    # ceiling solves E S_E(E) = V_RMAX with S_E = B (E - A)^2 / E: E = A + sqrt(V_RMAX / B)
    # (A = 1.5786, B = 0.44198 from the sample data's E_1, S_E1, E_2, S_E2)
    dc1c = next(j for j, k in enumerate(kinds) if k == "DC1C" and sim.init.efd[j] < 1.5)
    p = local_machine_params(sc, MachineId.from_position(dc1c))
    params = sim.dyn.exciter_params[dc1c]
    a = math.sqrt(params["S_E1"] * params["E_1"] / (params["S_E2"] * params["E_2"]))
    big_a = params["E_2"] - (params["E_1"] - params["E_2"]) / (a - 1)
    big_b = params["S_E2"] * params["E_2"] * (a - 1) ** 2 / (params["E_1"] - params["E_2"]) ** 2
    assert p.e_fd_min == 0.0
    assert p.e_fd_max == pytest.approx(big_a + math.sqrt(params["V_RMAX"] / big_b), rel=1e-9)
    assert field_voltage_limits("none", {}, 1.0) != field_voltage_limits("none", {}, 1.0)  # nan


def _aec_samples(kind_settings: dict) -> tuple[list[tuple[float, ...]], int]:
    """An AEC of machine 40 fed its equilibrium, then samples with E'_q 0.01 pu below it and
    V_t dipped (as in a fault): the estimates after each sample, and how many samples were
    limited."""
    sc = load_scenario("s2_fault_bus1")
    sim = Simulator(sc)
    j = 39
    params = local_machine_params(sc, MachineId.from_position(j))
    ctrl = make_controller("aec", params, kind_settings, sc.dt_control)
    m0 = sim.measurements().local(j)
    ctrl.update(m0)
    out = []
    for k in range(1, 6):
        m = replace(m0, step=k, t=k * sc.dt_control, e_q_prime=m0.e_q_prime - 0.01,
                    v_t=0.85 * m0.v_t)
        ctrl.update(m)
        out.append(tuple(ctrl.theta_hat))
    return out, ctrl.saturated_samples


def test_the_aec_stops_adapting_while_u_is_limited_with_anti_windup_freeze():
    base = {"aec": {"initial_estimates": "nominal", "u_max": 1e-6, "gains": [100.0] * 5}}
    frozen, limited = _aec_samples({**base, "aec": {**base["aec"], "anti_windup": "freeze"}})
    assert limited == 5
    assert all(np.array_equal(frozen[0], th) for th in frozen)  # no integration at all
    moving, limited = _aec_samples({**base, "aec": {**base["aec"], "anti_windup": "off"}})
    assert limited == 5 and not np.array_equal(moving[0], moving[-1])
    # with forcing open (V_t at 0.85 V_t0, where the law asks for u = 3.0 pu, under the
    # ceiling's 3.9) the same law is not limited, and it adapts
    forcing, limited = _aec_samples({**base, "aec": {**base["aec"], "anti_windup": "freeze"},
                                     "limit": {"mode": "forcing"}})
    assert limited < 5 and not np.array_equal(forcing[0], forcing[-1])
