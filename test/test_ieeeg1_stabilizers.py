"""IEEEG1 governors and IEEEST, ST2CUT stabilizers from a dyr file (spm_sim.governors,
spm_sim.stabilizers, their dyr loading in spm_sim.dynamics) on a small raw case, no
oracle: the initial state is steady, the Jacobian (with the stabilizer's V_SS at the
exciters' summing junction) equals central differences, what is not modelled is refused
naming the unit. The comparisons with ANDES are in test_case_readers.py
(test_genrou_gencls_tgov1_dyr_equals_andes[ieee14...], test_ieee14_st2cut_on_its_exst1_unit_
equals_andes, test_kundur_stabilizers_on_exdc2_units_equal_andes)."""

from __future__ import annotations

import numpy as np
import pytest
from test_genrou import (
    DC_EXCITER,
    GENROU,
    assert_jacobian_is_exact,
    refused_then_dropped,
    write_case,
)

from spm_sim.dynamics import DynamicsError
from spm_sim.scenario import load_scenario
from spm_sim.simulator import Simulator
from spm_sim.stabilizers import StabilizerError

# BUS2 ID2 K T1 T2 T3 UO UC PMAX PMIN T4 K1 K2 T5 K3 K4 T6 K5 K6 T7 K7 K8
IEEEG1_FULL = ("'IEEEG1' 1 0 0 20 0.5 0.1 0.2 0.5 -0.5 1.5 0.0 0.3 0.3 0 7.0 0.3 0 0.6 0.2 0 "
               "0.05 0.2 0 /\n")  # every state: lead-lag, four steam stages
IEEEG1_IEEE14 = ("'IEEEG1' 1 0 0 20 0.0 0.0 0.2 1.0 -1.0 0.95 0.0 0.1 0.0 0 0.0 0 0 0.0 0.3 0 "
                 "8.72 0.7 0 /\n")  # IEEE 14's with T1 = 0: T1, T5, T6 = 0 pass their input on
# MODE BUSR A1..A6 T1..T6 KS LSMAX LSMIN VCU VCL; electrical power, every filter present
IEEEST = ("'IEEEST' 1 3 0 0.05 0.002 0.03 0.001 0.02 0.0005 0.2 0.05 0.3 0.1 2.0 2.0 -0.05 "
          "0.05 -0.05 0 0 /\n")
# MODE BUSR MODE2 BUSR2 K1 K2 T1..T10 LSMAX LSMIN VCU VCL; speed and electrical power
ST2CUT = ("'ST2CUT' 1 1 0 3 0 10.0 -0.5 0.03 0.05 3.0 3.0 0.15 0.05 0.2 0.0 0.1 0.04 0.1 "
          "-0.1 0 0 /\n")
EXST1 = "'EXST1' 1 0.02 99 -99 0.01 0.02 50 0.02 9999 -9999 0.0 0.01 1.0 /\n"


def sim_of(tmp_path, text: str) -> Simulator:
    return Simulator(load_scenario(write_case(tmp_path, text)))


def perturbed(sim: Simulator, seed: int, small: float = 1e-4
              ) -> tuple[np.ndarray, np.ndarray]:
    """A point off the steady state; governor and stabilizer states moved little enough that
    the valve speeds and the stabilizers' outputs stay inside their limits (the slopes 1:
    their terms in the Jacobian)."""
    model = sim.model
    rng = np.random.default_rng(seed)
    x = sim.x + 1e-2 * rng.standard_normal(model.nx)
    for stab in [*model.governors, *model.stabilizers]:
        sl = slice(stab.offset, stab.offset + stab.bank.n_states)
        x[sl] = sim.x[sl] + small * rng.standard_normal(stab.bank.n_states)
    return x, sim.y + 1e-2 * rng.standard_normal(model.ny)


def test_ieeeg1_steady_with_an_exact_jacobian(tmp_path):
    sim = sim_of(tmp_path, f"1 {GENROU}3 {GENROU}1 {IEEEG1_FULL}3 {IEEEG1_IEEE14}"
                           f"1 'IEEEX1'{DC_EXCITER}")
    model = sim.model
    (gov,) = model.governors
    assert gov.bank.KIND == "IEEEG1"
    # unit 1: x_L, P, y_4..y_7; unit 3 (T_1 = T_5 = T_6 = 0): P, y_4, y_7
    assert gov.bank.n_states == 6 + 3
    assert sim.initial_mismatch < 1e-10
    assert np.allclose(model.mechanical(sim.x), sim.init.pm, rtol=0, atol=1e-14)
    x, y = perturbed(sim, 11)
    omega = x[sim.m:2 * sim.m]
    _, inside = gov.bank.valve_speed(x[gov.offset: gov.offset + gov.bank.n_states], omega)
    assert inside.all()  # the valve speed inside its rate limits: its slope is in the check
    assert_jacobian_is_exact(model, x, y)
    # beyond the rate limit the valve moves at U_O (slope 0 there)
    x[gov.offset + gov.bank.i_valve] -= 1.0
    f = gov.bank.derivatives(x[gov.offset: gov.offset + gov.bank.n_states], omega)
    assert np.allclose(f[gov.bank.i_valve], gov.bank.p.UO)
    assert_jacobian_is_exact(model, x, y)


def test_ieeeg1_moves_its_valve_through_a_fault(tmp_path):
    sim = sim_of(tmp_path, f"1 {GENROU}3 {GENROU}1 {IEEEG1_FULL}")
    (gov,) = sim.model.governors
    p0 = sim.x[gov.offset + gov.bank.i_valve].copy()
    for _ in range(60):
        sim.advance(np.zeros(sim.m))
    assert abs(sim.x[gov.offset + gov.bank.i_valve][0] - p0[0]) > 1e-4


@pytest.mark.parametrize("exciters", [("IEEEX1", "EXST1"), ("EXDC2", "IEEEX1")])
def test_stabilizers_steady_with_an_exact_jacobian(tmp_path, exciters):
    """IEEEST on unit 1 and ST2CUT on unit 3, each feeding its unit's exciter (DC1C family,
    EXST1): steady with V_SS = 0 at the start, exact Jacobian through the exciters' u."""
    rec = {"IEEEX1": f"'IEEEX1'{DC_EXCITER}", "EXDC2": f"'EXDC2'{DC_EXCITER}",
           "EXST1": EXST1}
    sim = sim_of(tmp_path, f"1 {GENROU}3 {GENROU}1 {rec[exciters[0]]}3 {rec[exciters[1]]}"
                           f"1 {IEEEST}3 {ST2CUT}1 {IEEEG1_FULL}")
    model = sim.model
    assert [(s.bank.KIND, s.units.tolist()) for s in model.stabilizers] == [
        ("IEEEST", [0]), ("ST2CUT", [1])]
    # IEEEST: Lag2ndOrd 2, LeadLag2ndOrd 2, LL1, LL2, washout; ST2CUT: two lags, washout,
    # LL1, LL2 (LL3's T8 = 0: a gain)
    assert [s.bank.n_states for s in model.stabilizers] == [7, 5]
    assert sim.initial_mismatch < 1e-10
    st = model.stator(sim.x, sim.y)
    assert np.max(np.abs(model.stabilizer_output(sim.x, st)[0])) < 1e-12
    x, y = perturbed(sim, 5)
    vss, slopes = model.stabilizer_output(x, model.stator(x, y))
    assert all(s.all() for s in slopes) and np.all(np.abs(vss) > 1e-6)
    model.u = 1e-2 * np.random.default_rng(2).standard_normal(sim.m)
    assert_jacobian_is_exact(model, x, y)


def test_stabilizer_acts_and_stays_within_its_limits(tmp_path):
    sim = sim_of(tmp_path, f"1 {GENROU}3 {GENROU}1 'IEEEX1'{DC_EXCITER}3 {EXST1}"
                           f"1 {IEEEST}3 {ST2CUT}")
    peak = np.zeros(sim.m)
    for _ in range(80):
        sim.advance(np.zeros(sim.m))
        vss = sim.model.stabilizer_output(sim.x, sim.model.stator(sim.x, sim.y))[0]
        peak = np.maximum(peak, np.abs(vss))
    assert np.all(peak > 1e-3) and peak[0] <= 0.05
    assert peak[1] == pytest.approx(0.1, abs=1e-15)  # ST2CUT's output at its LSMAX


def changed(record: str, old: str, new: str) -> str:
    assert record.count(old) == 1, (record, old)
    return record.replace(old, new)


def refused(tmp_path, text: str, error, match: str) -> None:
    with pytest.raises(error, match=match):
        sim_of(tmp_path, text)


def test_unmodelled_forms_are_refused_naming_the_unit(tmp_path):
    base = f"1 {GENROU}3 {GENROU}1 'IEEEX1'{DC_EXCITER}3 {EXST1}"
    refused(tmp_path, base + "1 " + changed(IEEEST, "'IEEEST' 1 3", "'IEEEST' 1 2"),
            StabilizerError, r"IEEEST at bus 1 \(.*small\.dyr:5\): MODE = 2 \(bus frequency "
            r"deviation\) is not modelled")
    refused(tmp_path, base + "3 " + changed(ST2CUT, "1 1 0 3 0", "1 1 0 5 0"),
            StabilizerError, r"ST2CUT at bus 3 .*MODE2 = 5 \(bus voltage\)")
    refused(tmp_path, base + "1 " + changed(IEEEST, "-0.05 0 0 /", "-0.05 1.1 0 /"),
            StabilizerError, r"IEEEST at bus 1 .*VCU, VCL other than 0")
    refused(tmp_path, base + "1 " + changed(IEEEST, " 2.0 2.0 -0.05", " 0.0 2.0 -0.05"),
            StabilizerError, r"IEEEST at bus 1 .*T5 = 0 \(no washout")
    refused(tmp_path, base + "3 " + changed(ST2CUT, " 3.0 3.0 ", " 3.0 0.0 "),
            StabilizerError, r"ST2CUT at bus 3 .*T4 must be > 0")
    refused(tmp_path, base + "1 " + changed(IEEEG1_FULL, "1 0 0 20", "1 3 1 20"),
            DynamicsError, r"small\.dyr:5: IEEEG1 at bus 1 id 1: a second machine \(BUS2 = "
            r"3, the double-shaft form\) is not modelled")
    refused(tmp_path, base + "3 " + changed(IEEEG1_IEEE14, "0.95 0.0 0.1 0.0 0 ",
                                                          "0.95 0.0 0.1 0.0 0.2 "),
            ValueError, r"IEEEG1 at bus 3 id 1 \(.*small\.dyr:5\): K2, K4, K6, K8 .* must "
            r"be 0")
    refused(tmp_path, base + "3 " + changed(IEEEG1_IEEE14, "0.0 0.2 1.0 -1.0", "0.0 0.0 1.0 "
                                                          "-1.0"),
            ValueError, r"IEEEG1 at bus 3 id 1 .*T3 must be > 0")


def test_stabilizer_without_a_simulated_exciter_is_refused_or_dropped(tmp_path):
    path = write_case(tmp_path, f"1 {GENROU}3 {GENROU}3 {EXST1}1 {IEEEST}")
    sim = refused_then_dropped(path, r"IEEEST at bus 1 id 1: its unit has no simulated "
                               r"exciter \(.*small\.dyr:4\)", "IEEEST")
    assert not sim.model.stabilizers
