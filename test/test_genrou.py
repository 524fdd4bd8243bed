"""GENROU machines and TGOV1 governors from a dyr file (spm_sim.genrou, spm_sim.governors,
spm_sim.dynamics.load_dyr_dynamics) on a small raw case, no oracle: the Jacobian equals
central differences of the residual, the initial state is a steady state (with r_a and
saturation), bad data are refused naming model, file and line. The comparison with ANDES
is test_case_readers.py::test_genrou_tgov1_dyr_runs_offline_and_equals_andes."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from test_case_readers import write_raw

from spm_sim.case import load_case
from spm_sim.case_io import CaseFileError, UnsupportedRecordError, UnsupportedRecordWarning
from spm_sim.dynamics import DynamicsError, load_dynamics
from spm_sim.genrou import quadratic_saturation
from spm_sim.scenario import ScenarioError, load_scenario
from spm_sim.simulator import Simulator
from spm_sim.simulator import run as run_offline

# Td10 Td20 Tq10 Tq20 H D xd xq xd1 xq1 xd2 xl S10 S12 (PSS/E order); saturated, on 100 MVA
GENROU = "'GENROU' 1 6.5 0.06 0.2 0.05 4.0 0.5 1.8 1.75 0.6 0.8 0.23 0.15 0.09 0.38 /\n"
TGOV1 = "'TGOV1' 1 0.05 0.05 1.05 0.3 1.0 2.1 0.1 /\n"
# TR KA TA TB TC VRMAX VRMIN KE TE KF1 TF1 Switch E1 SE1 E2 SE2 (NPCC's, saturated)
DC_EXCITER = " 1 0.02 50.0 0.06 0.0 0.0 7.3 -7.3 -0.02 0.5 0.08 1.0 0 2.0 0.0016 3.0 1.73 /\n"


def write_case(tmp_path, dyr_text: str, zr: float = 0.003):
    raw = write_raw(tmp_path)
    raw.write_text(raw.read_text().replace("100.0, 0,1,", f"100.0, {zr},1,"))
    dyr = tmp_path / "small.dyr"
    dyr.write_text(dyr_text)
    doc = {"name": "small_genrou", "case": {"raw": "small.raw", "dyr": "small.dyr"},
           "dynamics": "dyr", "h": 0.01, "dt_control": 0.01,
           "t_end": 1.0, "solver": {"tol": 1e-10},
           "events": [{"t": 0.2, "kind": "bus_fault", "bus": 2, "r": 0.0, "x": 0.05},
                      {"t": 0.3, "kind": "fault_clear", "bus": 2}]}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(doc))
    return tmp_path / "s.yaml"


def full_dyr() -> str:
    return f"1 {GENROU}3 {GENROU}1 {TGOV1}1 'IEEEX1'{DC_EXCITER}3 'EXDC2'{DC_EXCITER}"


def assert_jacobian_is_exact(model, x: np.ndarray, y: np.ndarray) -> None:
    """The model's analytic Jacobian at (x, y) equals central differences of its residual
    (step 1e-6) to 1e-6 of its largest entry."""
    jac = model.jacobian(x, y).toarray()
    z = np.concatenate([x, y])

    def res(v):
        return np.concatenate(model.residual(v[:model.nx], v[model.nx:]))
    num = np.column_stack([(res(z + e) - res(z - e)) / 2e-6 for e in np.eye(len(z)) * 1e-6])
    assert np.max(np.abs(jac - num)) < 1e-6 * max(1.0, np.max(np.abs(jac)))


def test_quadratic_saturation_through_its_two_points():
    a, b = quadratic_saturation(np.array([0.09, 0.0]), np.array([0.38, 0.0]))
    for psi, s in ((1.0, 0.09), (1.2, 0.38)):
        assert b[0] * (psi - a[0]) ** 2 / psi == pytest.approx(s, rel=1e-12)
    assert b[1] == 0.0  # S(1.0) = 0: no saturation


def test_genrou_initial_state_is_steady_and_the_jacobian_is_exact(tmp_path):
    sim = Simulator(load_scenario(write_case(tmp_path, full_dyr())))
    model = sim.model
    assert model.genrou and len(model.governors) == 1
    assert [g.bank.KIND for g in model.groups] == ["EXDC2", "IEEEX1"]
    # δ ω E'_d E'_q ψ_kd ψ_kq per machine, TGOV1's two states, V_C V_R E_FD X_F per exciter
    assert model.nx == 6 * 2 + 2 + 2 * 4
    assert sim.initial_mismatch < 1e-10  # the power flow's tolerance
    rng = np.random.default_rng(3)
    x = sim.x + 1e-2 * rng.standard_normal(model.nx)
    y = sim.y + 1e-2 * rng.standard_normal(model.ny)
    # saturated at this point (|ψ''| > A): the saturation terms are in the comparison
    assert np.all(model.stator(x, y).se > 0.0)
    assert np.all(np.abs(x[2:4]) > 1e-3)  # ω off synchronous: EXDC2's ω E_FD output
    assert_jacobian_is_exact(model, x, y)


def test_genrou_run_keeps_synchronism_and_the_governor_acts(tmp_path):
    sc = load_scenario(write_case(tmp_path, full_dyr()))
    run = run_offline(sc)
    assert run.diverged is None
    assert np.max(np.abs(run.omega)) > 1e-3  # the fault moves the machines
    sim = Simulator(sc)
    for _ in range(60):
        sim.advance(np.zeros(2))
    gov = sim.model.governors[0]
    pv = sim.x[gov.offset]  # the governed unit's valve has moved off its initial setting
    assert abs(pv - gov.bank.tm0[0]) > 1e-4


def refused_then_dropped(path, refused: str, dropped: str) -> Simulator:
    """The scenario at path refused (UnsupportedRecordError matching `refused`, from its dyr's
    reading or its simulation), then, with its case's drop_unsupported, simulated with a
    warning matching `dropped`."""
    with pytest.raises((UnsupportedRecordError, ScenarioError), match=refused):
        Simulator(load_scenario(path))
    doc = yaml.safe_load(path.read_text())
    doc["case"]["drop_unsupported"] = True
    path.write_text(yaml.safe_dump(doc))
    with pytest.warns(UnsupportedRecordWarning, match=dropped):
        return Simulator(load_scenario(path))


def test_dyr_dynamics_refuse_what_they_do_not_simulate(tmp_path):
    path = write_case(tmp_path, full_dyr() + "3 'GENTPJ' 1" + " 1.0" * 12 + " /\n")
    sim = refused_then_dropped(path, r"GENTPJ at bus 3 id 1.*small\.dyr:6", "GENTPJ")
    assert sim.model.genrou
    case = load_case(tmp_path / "small.raw")
    (tmp_path / "small.dyr").write_text(f"1 {GENROU}")
    with pytest.raises(DynamicsError, match=r"no GENROU, GENSAL or GENCLS record for the "
                       r"unit\(s\) at bus\(es\) \[3\]"):
        load_dynamics(tmp_path / "small.dyr", case)
    (tmp_path / "small.dyr").write_text(f"1 {GENROU}3 {GENROU}2 {TGOV1}")
    with pytest.raises(CaseFileError, match=r"small\.dyr:3: TGOV1 at bus 2 id 1: no such "
                       "generator"):
        load_dynamics(tmp_path / "small.dyr", case)
    (tmp_path / "small.dyr").write_text(f"1 {GENROU}3 'GENROU' 1 6.5 0.06 /\n")
    with pytest.raises(CaseFileError, match=r"small\.dyr:2: GENROU at bus 3: 2 parameters, "
                       "expected 14"):
        load_dynamics(tmp_path / "small.dyr", case)


def test_scenario_dyr_dynamics_go_with_genrou(tmp_path):
    path = write_case(tmp_path, full_dyr())
    doc = yaml.safe_load(path.read_text())
    doc["machine_model"] = "two_axis"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ScenarioError, match="genrou goes with a dyr"):
        load_scenario(path)
    doc["machine_model"] = "genrou"
    doc["case"] = "small.raw"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ScenarioError, match="'dyr' takes the case's dyr file"):
        load_scenario(path)


def test_aec_runs_closed_loop_on_genrou_machines_with_their_own_flux(tmp_path):
    """The AEC's E'_q (estimator `plant`) is GENROU's transient flux e'_q, the state."""
    from aec_node.closed_loop import run_closed_loop
    from spm_sim.units import OMEGA_S

    sc = load_scenario(write_case(tmp_path, full_dyr()))
    sim = Simulator(sc)
    meas = sim.measurements()
    assert np.array_equal(meas.e_q_prime, sim.x[3 * sim.m:4 * sim.m])
    base = run_offline(sc)
    run = run_closed_loop(sc, kinds=["aec", "aec"])
    assert run.diverged is None
    assert np.max(np.abs(run.u)) > 1e-3  # the controllers act
    assert not np.allclose(run.omega / OMEGA_S, base.omega / OMEGA_S, atol=1e-6)


def test_gencls_units_beside_genrou_stand_still_in_their_flux(tmp_path):
    """A GENCLS (constant E' behind r_a + j x'_d, x'_d the raw's ZSORCE X) as GENROU's
    classical unit: steady at the start, exact Jacobian, its E'_q and E'_d constant through
    a fault; an exciter on it is refused."""
    sc = load_scenario(write_case(tmp_path, f"1 {GENROU}3 'GENCLS' 1 4.0 0.0 /\n1 {TGOV1}"
                                  f"1 'IEEEX1'{DC_EXCITER}"))
    sim = Simulator(sc)
    assert sim.dyn.unit_type == ["GENROU", "GENCLS"]
    assert sim.initial_mismatch < 1e-10
    m = sim.m
    e0 = sim.x[[2 * m + 1, 3 * m + 1]].copy()
    assert e0[0] == 0.0 and e0[1] > 0.5
    model = sim.model
    rng = np.random.default_rng(5)
    x = sim.x + 1e-2 * rng.standard_normal(model.nx)
    x[2 * m + 1] = 0.0  # a classical unit's e'_d is 0
    y = sim.y + 1e-2 * rng.standard_normal(model.ny)
    assert_jacobian_is_exact(model, x, y)
    for _ in range(60):
        sim.advance(np.zeros(m))
    assert np.max(np.abs(sim.x[[2 * m + 1, 3 * m + 1]] - e0)) < 1e-12
    assert abs(sim.x[m + 1]) > 1e-3  # it swings
    (tmp_path / "small.dyr").write_text(f"1 {GENROU}3 'GENCLS' 1 4.0 0.0 /\n"
                                        f"3 'IEEEX1'{DC_EXCITER}")
    with pytest.raises(DynamicsError, match="on a GENCLS unit"):
        load_dynamics(tmp_path / "small.dyr", load_case(tmp_path / "small.raw"))


def test_exst1_from_a_dyr_steady_with_an_exact_jacobian(tmp_path):
    """EXST1 (spm_sim/exciters/exst1.py) with and without its transducer and lead-lag
    states: steady at the start, the Jacobian equals central differences."""
    # TR VIMAX VIMIN TC TB KA TA VRMAX VRMIN KC KF TF
    with_states = " 1 0.02 99 -99 0.01 0.02 50 0.02 9999 -9999 0.0 0.01 1.0 /\n"
    without = " 1 0.0 99 -99 0.0 0.0 50 0.02 9999 -9999 0.0 0.01 1.0 /\n"
    assert_steady_with_an_exact_jacobian(
        tmp_path, f"1 {GENROU}3 {GENROU}1 'EXST1'{with_states}3 'EXST1'{without}", "EXST1",
        4 + 2, seed=7)


def test_exst1_with_kc_reads_the_field_current_at_its_output_limit(tmp_path):
    """EXST1 with K_C != 0: its output limits V_RMAX - K_C X_ad I_fd, V_RMIN - K_C X_ad I_fd
    read the field current (a stator_input bank). Steady inside the limits; the Jacobian
    exact inside, and at the upper limit where E_FD follows X_ad I_fd (V_RMAX set so that
    V_F is beyond V_RMAX - K_C X_ad I_fd at the perturbed point)."""
    # TR VIMAX VIMIN TC TB KA TA VRMAX VRMIN KC KF TF
    inside = " 1 0.02 99 -99 0.01 0.02 50 0.02 9999 -9999 0.2 0.5 1.0 /\n"
    sim = assert_steady_with_an_exact_jacobian(
        tmp_path, f"1 {GENROU}3 {GENROU}1 'EXST1'{inside}3 'EXST1'{inside}", "EXST1", 8,
        seed=11)
    model = sim.model
    (grp,) = model.groups
    assert grp.bank.stator_input
    model.u = np.zeros(2)  # the helper's supplementary input taken back: steady
    assert np.max(np.abs(model.residual(sim.x, sim.y)[0])) < 1e-10
    rng = np.random.default_rng(11)
    x = sim.x + 1e-2 * rng.standard_normal(model.nx)
    y = sim.y + 1e-2 * rng.standard_normal(model.ny)
    # at the limit: V_F = (K_F/T_F)(V_R - X_W) > V_RMAX - K_C X_ad I_fd
    ifd = model.field_current_at(x, y)
    xs = x[grp.offset: grp.offset + grp.bank.n_states]
    vf = 0.5 * (xs[grp.bank._i["V_R"]] - xs[grp.bank._i["X_W"]])
    vrmax = float(np.min(vf + 0.2 * ifd)) - 0.05
    limited = inside.replace(" 9999 -9999 0.2", f" {vrmax!r} -9999 0.2")
    (tmp_path / "small.dyr").write_text(f"1 {GENROU}3 {GENROU}1 'EXST1'{limited}"
                                        f"3 'EXST1'{limited}")
    model = Simulator(load_scenario(tmp_path / "s.yaml")).model
    efd = model.efd(x, y)
    assert np.allclose(efd, vrmax - 0.2 * model.field_current_at(x, y), atol=1e-12)
    assert_jacobian_is_exact(model, x, y)


def assert_steady_with_an_exact_jacobian(tmp_path, dyr_text: str, kind: str, n_states: int,
                                         seed: int):
    """The dyr's exciters (one bank of `kind`): steady at the start, the Jacobian equal to
    central differences at a perturbed point with a supplementary input u."""
    sim = Simulator(load_scenario(write_case(tmp_path, dyr_text)))
    model = sim.model
    (grp,) = model.groups
    assert (grp.bank.KIND, grp.bank.n_states) == (kind, n_states)
    assert sim.initial_mismatch < 1e-10
    rng = np.random.default_rng(seed)
    x = sim.x + 1e-2 * rng.standard_normal(model.nx)
    y = sim.y + 1e-2 * rng.standard_normal(model.ny)
    model.u = 1e-2 * rng.standard_normal(2)
    assert_jacobian_is_exact(model, x, y)
    return sim


# TR VIMAX VIMIN KM TC TB KA TA VRMAX VRMIN KG KP KI VBMAX KC XL VGMAX THETAP TM VMMAX VMMIN
# (IEEE 14's, then one without the transducer and lead-lag, with a K_A lag state, and a
# K_C that puts I_N on F_EX's square-root piece)
ESST3A = (" 1 0.02 0.2 -0.2 8.0 1.0 5.0 20.0 0.0 99 -99 1.0 3.67 0.435 5.48 0.01 0.0098 3.86 "
          "3.33 0.4 99 0.0 /\n")
ESST3A_STATES = (" 1 0.0 0.2 -0.2 8.0 0.0 0.0 20.0 0.05 99 -99 1.0 3.67 0.435 5.48 2.0 0.0098 "
                 "3.86 3.33 0.4 99 0.0 /\n")


def test_esst3a_from_a_dyr_steady_with_an_exact_jacobian(tmp_path):
    """ESST3A (spm_sim/exciters/esst3a.py): its E_FD = V_B V_M reads the terminal voltage,
    the stator current and X_ad I_fd, so the plant's Jacobian chains through GENROU's; a
    zero T_M is refused naming file, line and unit."""
    sim = assert_steady_with_an_exact_jacobian(
        tmp_path, f"1 {GENROU}3 {GENROU}1 'ESST3A'{ESST3A}3 'ESST3A'{ESST3A_STATES}",
        "ESST3A", 3 + 2, seed=11)
    bank = sim.model.groups[0].bank
    assert bank.state_names == [("V_C", "V_LL", "V_M"), ("V_R", "V_M")]
    ifd, stator = sim.model.stator_inputs(sim.model.stator(sim.x, sim.y), sim.x, sim.y,
                                          sim.model.groups[0].units)
    i_n = bank._source(stator, ifd)["i_n"]
    assert i_n[0] < 0.433 < i_n[1] < 0.75  # F_EX's linear and square-root pieces
    (tmp_path / "small.dyr").write_text(f"1 {GENROU}3 {GENROU}1 'ESST3A'"
                                        + ESST3A.replace(" 3.33 0.4 ", " 3.33 0.0 "))
    with pytest.raises(CaseFileError, match=r"small\.dyr:3: ESST3A at bus 1 id 1: ESST3A unit "
                       r"0: T_M must be > 0"):
        Simulator(load_scenario(tmp_path / "s.yaml"))


def test_esdc2a_from_a_dyr_steady_with_an_exact_jacobian(tmp_path):
    """ESDC2A (the DC1C bank, spm_sim/exciters/dc1c.py ESDC2ABank): saturated, V_RMAX = 0
    read as 999 (times V_T), no transducer state (ANDES's ESDC2A feeds the bus voltage to
    its error); TF1 = 0 is refused."""
    # TR KA TA TB TC VRMAX VRMIN KE TE KF TF1 Switch E1 SE1 E2 SE2 (WECC's unit at bus 10)
    rec = " 1 0.02 50.0 0.05 0.02 0.0 0.0 -3.0 0.0 0.512 0.07 1.3 0 3.9825 0.5 5.31 1.049 /\n"
    limited = rec.replace(" 0.0 -3", " 5.0 -3")
    sim = assert_steady_with_an_exact_jacobian(
        tmp_path, f"1 {GENROU}3 {GENROU}1 'ESDC2A'{rec}3 'ESDC2A'{limited}", "ESDC2A", 2 * 4,
        seed=13)
    bank = sim.model.groups[0].bank
    assert bank.state_names[0] == ("V_LL", "V_R", "E_FD", "X_F")
    assert bank.params["V_RMAX"].tolist() == [999.0, 5.0]
    (tmp_path / "small.dyr").write_text(f"1 {GENROU}3 {GENROU}1 'ESDC2A'"
                                        + rec.replace(" 0.07 1.3 ", " 0.07 0.0 "))
    with pytest.raises(CaseFileError, match=r"small\.dyr:3: ESDC2A at bus 1 id 1: ESDC2A unit "
                       r"0: T_F \(TF1\) must be > 0"):
        Simulator(load_scenario(tmp_path / "s.yaml"))


def test_sexs_from_a_dyr_steady_with_an_exact_jacobian(tmp_path):
    """SEXS (spm_sim/exciters/sexs.py) with and without its lead-lag state (T_B = 0);
    T_E = 0 is refused."""
    # TA/TB TB K TE EMIN EMAX (ANDES's kundur_sexs data; the second without a lead-lag)
    rec, no_ll = " 1 0.4 5.0 20.0 0.83 0.0 5.0 /\n", " 1 0.4 0.0 20.0 0.5 -5.0 5.0 /\n"
    assert_steady_with_an_exact_jacobian(
        tmp_path, f"1 {GENROU}3 {GENROU}1 'SEXS'{rec}3 'SEXS'{no_ll}", "SEXS", 3, seed=17)
    (tmp_path / "small.dyr").write_text(f"1 {GENROU}3 {GENROU}3 'SEXS'"
                                        + rec.replace(" 0.83 ", " 0.0 "))
    with pytest.raises(CaseFileError, match=r"small\.dyr:3: SEXS at bus 3 id 1: SEXS unit 0: "
                       r"T_E must be > 0"):
        Simulator(load_scenario(tmp_path / "s.yaml"))
