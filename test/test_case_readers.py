"""Case readers (MATPOWER .m, PSS/E raw v32/v33, dyr model check) and their power flows.

Oracles (ANDES 2.0 in its own venv, scripts/andes_pf_oracle.py; under CI=true never skipped):
ANDES reads the same files with its own parsers and solves its power flow to 1e-12 pu, with
its 1e-8 line regularization compensated; the product's power flow of each file equals it to
1e-8 pu in |V| and 1e-8 rad in angle at every bus: IEEE 14, Kundur, NPCC and WECC (ANDES's
raw files, all v32), MATPOWER case14 and case300 (.m) and test/data/three_winding.raw (v33).
The measured differences are in docs/cases.md (`-s` prints them). MATPOWER's case118.m gives
the same power flow as config/case118's CSV tables to machine precision. Kundur's raw file
and GENCLS dyr run end to end offline and equal ANDES GENCLS on the same data. The readers'
errors name file and line; unsupported records are refused, or dropped with a warning
listing them.
"""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from conftest import load_script

from spm_analysis.run_measures import machine_inertia
from spm_sim import psse_raw
from spm_sim.case import CaseSpec, load_case
from spm_sim.case_io import (
    CaseError,
    CaseFileError,
    UnsupportedRecordError,
    UnsupportedRecordWarning,
)
from spm_sim.powerflow import run_power_flow
from spm_sim.psse_dyr import read_dyr
from spm_sim.scenario import ScenarioError, load_scenario
from spm_sim.simulator import Simulator
from spm_sim.simulator import run as run_offline
from spm_sim.trajectory import RunMetadata
from spm_sim.units import OMEGA_S

PF_TOL = 1e-8
ORACLE_FILES = ("ieee14/ieee14.raw", "kundur/kundur.raw", "npcc/npcc.raw", "wecc/wecc.raw",
                "matpower/case14.m", "matpower/case300.m", "GBnetwork/GBnetwork.m")
# ours: a 3-winding transformer (star bus), a phase shifter and a transformer with taps in kV
# and its impedance on its own MVA and kV (CW = 2, CZ = 2), which ANDES's cases lack. No
# magnetizing admittance: ANDES 2.0 puts it on both ends of its Line (docs/cases.md); WINDV2 =
# 1 with CW = 1 (ANDES reads CW = 1 as the tap WINDV1 alone).
THREE_WINDING = Path(__file__).parent / "data" / "three_winding.raw"


@pytest.fixture(scope="module")
def andes_cases(andes_ready):
    return load_script("andes_pf_oracle").andes_case_dir()


@pytest.fixture(scope="module")
def andes_pf(andes_cases, tmp_path_factory):
    oracle = load_script("andes_pf_oracle")
    files = [str(andes_cases / f) for f in ORACLE_FILES]
    out = oracle.run_pf_oracle([*files, str(THREE_WINDING)], tmp_path_factory.mktemp("andes_pf"))
    return {**{f: out[str(andes_cases / f)] for f in ORACLE_FILES},
            THREE_WINDING.name: out[str(THREE_WINDING)]}


@pytest.mark.parametrize("name", ORACLE_FILES)
def test_power_flow_equals_andes(name, andes_cases, andes_pf):
    ref = andes_pf[name]
    assert ref["converged"]
    case = load_case(andes_cases / name)
    pf = run_power_flow(case)
    # the same buses (none of these cases has a 3-winding transformer, whose star bus ANDES
    # numbers its own way)
    assert sorted(ref["bus"]) == sorted(case.bus_numbers.tolist())
    rows = case.bus_rows(np.array(ref["bus"]))
    dvm = np.max(np.abs(pf.vm[rows] - np.array(ref["vm"])))
    dva = np.max(np.abs(pf.va[rows] - np.array(ref["va"])))
    print(f"{name}: {case.n_bus} buses, max |dV| {dvm:.1e} pu, max |d angle| {dva:.1e} rad "
          f"(ANDES: {ref['iterations']} iterations to {ref['tol']:.0e})")  # docs/cases.md: -s
    assert dvm < PF_TOL and dva < PF_TOL


def test_three_winding_transformer_equals_andes(andes_pf):
    ref = andes_pf[THREE_WINDING.name]
    assert ref["converged"]
    case = load_case(THREE_WINDING)
    pf = run_power_flow(case)
    # the star bus: ours is numbered 10^ceil(log10(max bus + 1)) + k, ANDES's its own way
    (ours,) = set(case.bus_numbers.tolist()) - set(ref["bus"])
    (theirs,) = set(ref["bus"]) - set(case.bus_numbers.tolist())
    assert ours == 11
    rows = case.bus_rows(np.array([ours if b == theirs else b for b in ref["bus"]]))
    dvm = np.max(np.abs(pf.vm[rows] - np.array(ref["vm"])))
    dva = np.max(np.abs(pf.va[rows] - np.array(ref["va"])))
    print(f"{THREE_WINDING.name}: max |dV| {dvm:.1e} pu, max |d angle| {dva:.1e} rad")
    assert dvm < PF_TOL and dva < PF_TOL
    # the phase shifter's 2 degrees are in the angles (bus 4 behind bus 2 by more than that)
    assert pf.va[case.bus_index[2]] - pf.va[case.bus_index[4]] > np.radians(2.0)


def test_case118_from_the_m_file_equals_the_csv_tables(andes_cases):
    m = load_case(andes_cases / "matpower" / "case118.m")
    csv = load_case("case118")
    assert (m.n_bus, m.n_gen, m.n_branch, m.base_mva) == (118, 54, 186, 100.0)
    for table in ("bus", "gen", "branch"):
        a, b = getattr(m, table), getattr(csv, table)
        for col in b:
            if col in ("RATE_A", "TAP"):  # PYPOWER's copy: RATE_A 9900 for MATPOWER's 0
                continue
            assert np.array_equal(a[col], b[col]), (table, col)
    # TAP: MATPOWER's 0 is the same as 1 (no transformer); PYPOWER's copy writes 0 on one row
    assert np.array_equal(np.where(m.branch["TAP"] == 0, 1.0, m.branch["TAP"]),
                          np.where(csv.branch["TAP"] == 0, 1.0, csv.branch["TAP"]))
    pf_m, pf_csv = run_power_flow(m), run_power_flow(csv)
    assert np.max(np.abs(pf_m.vm - pf_csv.vm)) <= 1e-15
    assert np.max(np.abs(pf_m.va - pf_csv.va)) <= 1e-15
    assert np.array_equal(pf_m.qg, pf_csv.qg)


def test_shipped_dyr_models_are_listed_and_others_refused(andes_cases):
    npcc = load_case(CaseSpec(str(andes_cases / "npcc/npcc.raw"),
                              str(andes_cases / "npcc/npcc_full.dyr")))
    assert "GENROU x27" in npcc.notes[-1] and "dynamics: dyr" in npcc.notes[-1]
    # ANDES's own "Line 'Toggle' ..." record in its IEEE 14 dyr is not a PSS/E model record
    with pytest.raises(UnsupportedRecordError, match=r"Toggle.*ieee14\.dyr:\d+"):
        load_case(CaseSpec(str(andes_cases / "ieee14/ieee14.raw"),
                           str(andes_cases / "ieee14/ieee14.dyr")))


# --------------------------------------------- Kundur from its raw and GENCLS dyr, offline
def gencls_dynamics(case, raw, dyr) -> dict:
    """A dynamics file (spm_sim.dynamics) of a raw case's GENCLS units: H and D from the dyr,
    x'_d = the generator record's ZSORCE X on MBASE, as PSS/E's GENCLS takes it (the case
    keeps no ZSORCE, so the raw generator records are read here). The classical model uses
    x'_d, H and D only; the two-axis fields are placeholders the file format requires."""
    _, sections = psse_raw._sections(raw, raw.read_text().split("\n"))
    source = {r.int(0): (r.num(8), r.num(10))
              for r in psse_raw._records(raw, "generator", sections["generator"])}
    units = []
    for rec in read_dyr(dyr):
        if rec.model.upper() != "GENCLS":
            continue
        (row,) = np.flatnonzero(case.gen["GEN_BUS"] == rec.bus)
        mva, x = source[rec.bus]
        units.append({"gen": int(row), "bus": rec.bus, "mva": mva, "xd_p": x, "xq_p": x,
                      "xd": 2 * x, "xq": 2 * x, "Td0_p": 1.0, "Tq0_p": 1.0,
                      "H": float(rec.params[0]), "D": float(rec.params[1])})
    return {"units": units}


def test_kundur_gencls_runs_offline_and_equals_andes(andes_cases, tmp_path):
    """ANDES's Kundur raw and GENCLS dyr (its Line 'Toggle' record dropped) end to end: the
    scenario's case mapping, the power flow, classical machines, a fault and a line trip,
    against ANDES GENCLS on the same data (scripts/andes_env.classical_spec, as
    test_andes_crosscheck.py does for case118). The fault is x = 0.01 pu: with ANDES
    Fault's default 1e-4 ANDES's Newton gives up at the fault (its step reduced to zero)."""
    andes_env = load_script("andes_env")
    raw, dyr = andes_cases / "kundur/kundur.raw", andes_cases / "kundur/kundur_gencls.dyr"
    with pytest.warns(UnsupportedRecordWarning, match="Toggle"):
        case = load_case(CaseSpec(str(raw), str(dyr), drop_unsupported=True))
    (tmp_path / "kundur_gencls.yaml").write_text(yaml.safe_dump(gencls_dynamics(case, raw, dyr)))
    (tmp_path / "kundur.yaml").write_text(yaml.safe_dump({
        "name": "kundur_gencls_fault8",
        "case": {"raw": str(raw), "dyr": str(dyr), "drop_unsupported": True},
        "dynamics": "kundur_gencls.yaml", "machine_model": "classical",
        "exciter_input": "none", "load_model": {"kind": "impedance"}, "h": 0.01,
        "dt_control": 0.01, "t_end": 3.0, "controllers": {"default": "none"},
        "solver": {"tol": 1e-10},
        "events": [{"t": 0.5, "kind": "bus_fault", "bus": 8, "r": 0.0, "x": 0.01},
                   {"t": 0.6, "kind": "fault_clear", "bus": 8},
                   {"t": 0.6, "kind": "line_outage", "from_bus": 7, "to_bus": 8}]}))
    with pytest.warns(UnsupportedRecordWarning):
        sc = load_scenario(tmp_path / "kundur.yaml")
        sim = Simulator(sc)
        run = run_offline(sc)
    assert len(sim.dyn) == 4 and run.diverged is None
    t, omega_pu, delta = run.t, run.omega / OMEGA_S, run.delta
    spec = andes_env.classical_spec(sim.case, sim.dyn, sc.events, sc.h, sc.t_end,
                                    load_model=sc.load_model, tol=1e-10, max_iter=30,
                                    honest=1, event_eps=1e-7)
    spec["pflow_tol"] = 1e-12
    out = andes_env.run_oracle(spec, tmp_path / "andes")
    assert bool(out["converged"]), out["stderr"][-2000:]
    rows = np.array([np.flatnonzero(np.abs(out["t"] - tk) <= 1e-6)[-1] for tk in t[1:]])
    d_omega = np.max(np.abs(omega_pu[1:] - (out["omega"][rows] - 1.0)))
    rel, rel_a = delta[1:] - delta[1:, :1], out["delta"][rows] - out["delta"][rows][:, :1]
    d_angle = np.rad2deg(np.max(np.abs(rel - rel_a)))
    print(f"Kundur GENCLS: max |d omega| {d_omega:.1e} pu, max |d(delta_j - delta_1)| "
          f"{d_angle:.1e} deg")
    # the run moves well beyond the tolerances: the comparison means something
    assert np.max(np.abs(omega_pu)) > 1e-3 and np.rad2deg(np.ptp(rel, axis=0)).max() > 10
    assert d_omega < 1e-5 and d_angle < 0.01


# ------------------------------ GENROU and TGOV1 from ANDES's dyr files, against ANDES itself
def write_dyr_subset(records, models: set[str], path: Path) -> list[str]:
    """A dyr file of the records of `models` only (the same file for both tools; 'MODEL@bus'
    keeps one unit's record of a model); the models left out, as 'MODEL@bus'."""
    kept = [r for r in records if r.bus is not None and (
        r.model.upper() in models or f"{r.model.upper()}@{r.bus}" in models)]
    path.write_text("".join(f"{r.bus} '{r.model}' {r.id} {' '.join(r.params)} /\n"
                            for r in kept))
    return [f"{r.model}@{r.bus}" for r in records if r not in kept]


def machine_id(value) -> str:
    """A PSS/E machine id as both tools spell it ('1', '1 ', ANDES's '1.0')."""
    text = str(value).strip().strip("'").strip()
    try:
        number = float(text)
    except ValueError:
        return text
    return str(int(number)) if number.is_integer() else text


def dyr_run_against_andes(andes_cases, tmp_path, name: str, dyr_name: str | Path,
                          models: set[str], bus: int, x_fault: float, raw: Path | None = None,
                          andes_tol: float = 1e-10, extra_records: str = "",
                          andes_dyr: Path | None = None) -> dict:
    """ANDES's raw file (or `raw`) and the `models` records of its dyr with `dynamics: dyr`:
    a 0.1 s bus fault (reactance x_fault), 5 s at h = 0.01 s, the implicit trapezoid in both
    tools (`dyr_name` an absolute path: a dyr file of the test's own); ANDES reads the same
    files with its own parsers and dyr mapping (scripts/andes_oracle.build_from_files), or
    `andes_dyr` in place of our dyr (the same system in models ANDES has);
    `extra_records` (dyr text) join the file. The differences per sample, and our run."""
    andes_env = load_script("andes_env")
    tmp_path.mkdir(parents=True, exist_ok=True)
    raw = raw or andes_cases / name / f"{name}.raw"
    dyr = tmp_path / f"{name}_subset.dyr"
    left_out = write_dyr_subset(read_dyr(andes_cases / name / dyr_name), models, dyr)
    dyr.write_text(dyr.read_text() + extra_records)
    (tmp_path / "s.yaml").write_text(yaml.safe_dump({
        "name": f"{name}_dyr_fault{bus}", "case": {"raw": str(raw), "dyr": str(dyr)},
        "dynamics": "dyr", "load_model": {"kind": "impedance"}, "h": 0.01,
        "dt_control": 0.01, "t_end": 5.0, "controllers": {"default": "none"},
        "solver": {"tol": 1e-10},
        "events": [{"t": 0.5, "kind": "bus_fault", "bus": bus, "r": 0.0, "x": x_fault},
                   {"t": 0.6, "kind": "fault_clear", "bus": bus}]}))
    sc = load_scenario(tmp_path / "s.yaml")
    assert sc.machine_model == "genrou"
    sim = Simulator(sc)
    assert sim.initial_mismatch < 1e-10  # ANDES's initialization is a steady state here too
    run = run_offline(sc)
    assert run.diverged is None
    spec = andes_env.files_spec(raw, andes_dyr or dyr, sim.case, sc.events, sc.h, sc.t_end,
                                load_model=sc.load_model, tol=andes_tol, max_iter=30, honest=1,
                                event_eps=1e-7)
    spec["pflow_tol"] = 1e-12
    out = andes_env.run_oracle(spec, tmp_path / "andes")
    assert bool(out["converged"]), out["stderr"][-2000:]
    # the same machine by bus and PSS/E id (NPCC has two units on a bus)
    theirs = list(zip(out["gen_bus"].tolist(), map(machine_id, out["gen_id"]), strict=True))
    sources = psse_raw.generator_sources(raw)
    order = [theirs.index((sources[g].bus, machine_id(sources[g].id)))
             for g in sim.dyn.gen_rows]
    rows = np.array([np.flatnonzero(np.abs(out["t"] - tk) <= 1e-6)[-1] for tk in run.t[1:]])
    omega_a, delta_a = out["omega"][rows][:, order] - 1.0, out["delta"][rows][:, order]
    omega_pu = run.omega[1:] / OMEGA_S
    rel, rel_a = run.delta[1:] - run.delta[1:, :1], delta_a - delta_a[:, :1]
    d_omega = np.max(np.abs(omega_pu - omega_a), axis=1)
    d_angle = np.rad2deg(np.max(np.abs(rel - rel_a), axis=1))
    d_init = np.max(np.abs(out["delta0"][order] - sim.init.delta))
    print(f"{name} {'+'.join(sorted(models))} ({len(sim.dyn)} machines; left out "
          f"{', '.join(left_out)}), fault x = {x_fault}: max |d omega| {d_omega.max():.1e} pu, "
          f"max |d(delta_j - delta_1)| {d_angle.max():.1e} deg, initial |d delta| "
          f"{d_init:.1e} rad")  # docs/cases.md quotes these (-s)
    assert d_init < 1e-9
    return {"t": run.t[1:], "d_omega": d_omega, "d_angle": d_angle,
            "omega_max": np.max(np.abs(omega_pu)),
            "swing_deg": np.rad2deg(np.ptp(rel, axis=0)).max(), "scenario": sc}


# (case, its dyr, fault bus, the models kept): IEEE 14's GENROU have saturation (S(1.0) =
# 0.09), Kundur's not, its unit at bus 2 an EXST1; WECC's GENCLS file (29 classical units)
DYR_ORACLE_CASES = (("ieee14", "ieee14.dyr", 4, ("GENROU", "TGOV1", "EXST1", "IEEEG1")),
                    ("kundur", "kundur_full.dyr", 8, ("GENROU", "TGOV1")),
                    ("wecc", "wecc_gencls.dyr", 10, ("GENCLS",)))


@pytest.mark.parametrize(("name", "dyr_name", "bus", "models"), DYR_ORACLE_CASES)
def test_genrou_gencls_tgov1_dyr_equals_andes(name, dyr_name, bus, models, andes_cases,
                                              tmp_path):
    """Machines, TGOV1, IEEEG1 and EXST1 (the other exciters and the stabilizers left out of
    the file both tools read: those units' E_fd stays constant in both)."""
    r = dyr_run_against_andes(andes_cases, tmp_path, name, dyr_name, set(models), bus, 0.01)
    # the run moves well beyond the tolerances: the comparison means something
    assert r["omega_max"] > 1e-3 and r["swing_deg"] > 10
    assert r["d_omega"].max() < 1e-5 and r["d_angle"].max() < 0.01


def first_regulator_limit(sc) -> float:
    """The first sample time at which an exciter's V_R sits at one of its limits."""
    sim = Simulator(sc)
    while not sim.done:
        sim.advance(np.zeros(sim.m))
        for grp in sim.model.groups:
            b = grp.bank
            lo, hi = b.box_limits(None, np.hypot(*sim.model.terminal(sim.y))[grp.units])
            idx = [grp.offset + b.state_index(i, "V_R") for i in range(b.n_units)]
            loc = [b.state_index(i, "V_R") for i in range(b.n_units)]
            if np.any((sim.x[idx] >= hi[loc]) | (sim.x[idx] <= lo[loc])):
                return sim.t
    return np.inf


def test_kundur_full_dyr_with_exdc2_equals_andes(andes_cases, tmp_path):
    """Kundur's whole dyr (GENROU, EXDC2, TGOV1). A fault that keeps the EXDC2 regulators off
    their limits: within 1e-5 pu and 0.01 deg of ANDES. A severe fault drives V_R to its
    anti-windup limit: equal to 1e-8 pu until then; after, a remaining difference with a
    known cause (docs/cases.md: in the step where the limit engages ANDES's AntiWindup
    resets V_R after the exciter's other equations have used its unclamped iterate), held
    here at the size measured."""
    models = {"GENROU", "EXDC2", "TGOV1"}
    mild = dyr_run_against_andes(andes_cases, tmp_path / "mild", "kundur", "kundur_full.dyr",
                                 models, 8, 0.3)
    assert first_regulator_limit(mild["scenario"]) == np.inf
    assert mild["omega_max"] > 5e-4 and mild["swing_deg"] > 3
    assert mild["d_omega"].max() < 1e-5 and mild["d_angle"].max() < 0.01
    hard = dyr_run_against_andes(andes_cases, tmp_path / "hard", "kundur", "kundur_full.dyr",
                                 models, 8, 0.01)
    t_lim = first_regulator_limit(hard["scenario"])
    before = hard["t"] < t_lim - 1e-9
    print(f"kundur EXDC2 at its limit from t = {t_lim:.2f} s; before: max |d omega| "
          f"{hard['d_omega'][before].max():.1e} pu")
    assert 0.5 < t_lim < 0.6
    assert hard["d_omega"][before].max() < 1e-8
    assert hard["d_omega"].max() < 1e-4 and hard["d_angle"].max() < 0.5


def stabilizer_peaks(sc) -> np.ndarray:
    """Per machine, the largest |V_SS| of its stabilizer over a run (0 without one)."""
    sim = Simulator(sc)
    peak = np.zeros(sim.m)
    while not sim.done:
        sim.advance(np.zeros(sim.m))
        out = sim.model.stabilizer_output(sim.x, sim.model.stator(sim.x, sim.y))[0]
        peak = np.maximum(peak, np.abs(out))
    return peak


def test_ieee14_st2cut_on_its_exst1_unit_equals_andes(andes_cases, tmp_path):
    """IEEE 14's own ST2CUT of the EXST1 unit at bus 2 (speed input, its output clipped at
    LSMAX = 0.05 during the fault) with the machines, TGOV1 and IEEEG1 governors: within
    1e-5 pu and 0.01 deg of ANDES. (Its other stabilizers sit on ESST3A units: left out.)"""
    models = {"GENROU", "TGOV1", "EXST1", "IEEEG1", "ST2CUT@2"}
    r = dyr_run_against_andes(andes_cases, tmp_path, "ieee14", "ieee14.dyr", models, 4, 0.01)
    peak = stabilizer_peaks(r["scenario"])
    print(f"ieee14 ST2CUT@2: max |V_SS| {peak[1]:.3f} pu")
    assert peak[1] > 0.01  # the stabilizer acts (it reaches its LSMAX = 0.05)
    assert r["omega_max"] > 1e-3 and r["swing_deg"] > 10
    assert r["d_omega"].max() < 1e-5 and r["d_angle"].max() < 0.01


def test_ieee14_exst1_with_kc_equals_andes(andes_cases, tmp_path):
    """IEEE 14's EXST1 with K_C = 0.2 (ANDES's default; the file's is 0): the bank reads the
    field current (stator_input), a whole run within 1e-5 pu and 0.01 deg of ANDES. Its
    output limiter stays off here (V_RMAX 9999): docs/cases.md says what happens where it
    engages."""
    records = [replace(r, params=(*r.params[:9], "0.2", *r.params[10:]))
               if r.model.upper() == "EXST1" else r
               for r in read_dyr(andes_cases / "ieee14" / "ieee14.dyr")]
    dyr = tmp_path / "ieee14_kc.dyr"
    write_dyr_subset(records, {"GENROU", "TGOV1", "EXST1", "IEEEG1"}, dyr)
    r = dyr_run_against_andes(andes_cases, tmp_path / "run", "ieee14", dyr,
                              {"GENROU", "TGOV1", "EXST1", "IEEEG1"}, 4, 0.01)
    (grp,) = Simulator(r["scenario"]).model.groups
    assert grp.bank.KIND == "EXST1" and grp.bank.stator_input
    assert r["omega_max"] > 1e-3 and r["swing_deg"] > 10
    assert r["d_omega"].max() < 1e-5 and r["d_angle"].max() < 0.01


def ieeeg1_limit_times(sc) -> tuple[float, float]:
    """The first sample times at which an IEEEG1's valve speed is at a rate limit and its
    valve position at P_MAX or P_MIN (inf: never)."""
    sim = Simulator(sc)
    (gov,) = [g for g in sim.model.governors if g.bank.KIND == "IEEEG1"]
    bank, t_rate, t_pos = gov.bank, np.inf, np.inf
    while not sim.done:
        sim.advance(np.zeros(sim.m))
        xs = sim.x[gov.offset: gov.offset + bank.n_states]
        if not bank.valve_speed(xs, sim.x[sim.m + gov.units])[1].all():
            t_rate = min(t_rate, sim.t)
        pos = xs[bank.i_valve]
        if np.any((pos >= bank.p.PMAX - 1e-12) | (pos <= bank.p.PMIN + 1e-12)):
            t_pos = min(t_pos, sim.t)
    return t_rate, t_pos


def test_ieee14_ieeeg1_at_its_limits_equals_andes(andes_cases, tmp_path):
    """IEEE 14's IEEEG1 records with tight limits (U_O = -U_C = 0.05 pu/s, P_MAX = 0.41 pu
    just above τ_m0 = 0.4): the valve speed at its rate limit from 0.59 s, the valve position
    at its anti-windup P_MAX from 2.2 s; still within 1e-5 pu and 0.01 deg of ANDES."""
    rec = ("{} 'IEEEG1' 1 0 0 20.0 0.1 0.0 0.2 0.05 -0.05 0.41 0.0 0.1 0.0 0 0.0 0 0 0.0 0.3 0 "
           "8.72 0.7 0 /\n")
    r = dyr_run_against_andes(andes_cases, tmp_path, "ieee14", "ieee14.dyr",
                              {"GENROU", "TGOV1", "EXST1", "ST2CUT@2"}, 4, 0.01,
                              extra_records=rec.format(2) + rec.format(3))
    t_rate, t_pos = ieeeg1_limit_times(r["scenario"])
    print(f"ieee14 IEEEG1 at its rate limit from {t_rate:.2f} s, at P_MAX from {t_pos:.2f} s")
    assert t_rate < 1.0 and t_pos < 4.0
    assert r["d_omega"].max() < 1e-5 and r["d_angle"].max() < 0.01


# A stabilizer on each of Kundur's EXDC2 units, data from ANDES's files: IEEEST of
# electrical power (IEEE 14's, bus 3) with a second-order filter A1 = 0.1, A2 = 0.01 in place
# of its zeros (docs/cases.md: with A1 = A2 = 0 ANDES's Newton fails at the fault), ST2CUT
# of electrical power (WECC's bus 29), ST2CUT of speed (WECC's bus 10), IEEEST of speed
# (IEEE 14's filters, KS = 20)
KUNDUR_STABILIZERS = (
    "1 'IEEEST' 1 3 0 0.1 0.01 0 0 0 0 0 0 0 0.75 1.0 4.2 -2.0 0.1 -0.1 0 0 /\n"
    "2 'ST2CUT' 1 3 0 0 0 -3.5 0 0 0 1.0 1.0 0 3.0 0.08 0.027 0.08 0.027 0.1 -0.1 0 0 /\n"
    "3 'ST2CUT' 1 1 0 0 0 10.0 0 0 0 3.0 3.0 0.15 0.05 0.15 0.05 0.15 0.05 0.05 -0.05 0 0 /\n"
    "4 'IEEEST' 1 1 0 0 0 0 0 0 0 0 0 0 0.75 1.0 4.2 20.0 0.1 -0.1 0 0 /\n")


def test_kundur_stabilizers_on_exdc2_units_equal_andes(andes_cases, tmp_path):
    """Kundur's whole dyr (GENROU, EXDC2, TGOV1) with IEEEST and ST2CUT stabilizers of
    speed and of electrical power on its EXDC2 units (KUNDUR_STABILIZERS), a fault that
    keeps the EXDC2 regulators off their limits: within 1e-5 pu and 0.01 deg of ANDES, every
    stabilizer's output well off 0."""
    models = {"GENROU", "EXDC2", "TGOV1"}
    r = dyr_run_against_andes(andes_cases, tmp_path, "kundur", "kundur_full.dyr", models, 8,
                              0.3, extra_records=KUNDUR_STABILIZERS)
    assert first_regulator_limit(r["scenario"]) == np.inf
    peak = stabilizer_peaks(r["scenario"])
    print(f"kundur IEEEST@1,4 + ST2CUT@2,3: max |V_SS| {np.round(peak, 4)} pu")
    assert np.all(peak > 1e-3)  # every stabilizer acts
    assert r["omega_max"] > 5e-4 and r["swing_deg"] > 3
    assert r["d_omega"].max() < 1e-5 and r["d_angle"].max() < 0.01


def test_wecc_ieeeg1_and_st2cut_on_exst1_units_equal_andes(andes_cases, tmp_path):
    """WECC's 29 GENROU with their IEEEG1 governors (MBASE up to 4300 MVA: K, PMAX, PMIN from
    the machine base), its 17 EXST1 exciters and the ST2CUT stabilizers on 16 of them (speed
    and electrical power inputs): within 1e-5 pu and 0.01 deg of ANDES. Left out: the ESDC2A
    and ESST3A units' exciters and stabilizers, and the IEEEST of the EXST1 unit at bus 115
    (electrical power through A1 = A2 = 0: ANDES's Newton fails at the fault with it,
    docs/cases.md)."""
    records = read_dyr(andes_cases / "wecc" / "wecc_full.dyr")
    on_exst1 = {r.bus for r in records if r.model.upper() == "EXST1"}
    models = {"GENROU", "IEEEG1", "EXST1"} | {f"ST2CUT@{b}" for b in on_exst1}
    r = dyr_run_against_andes(andes_cases, tmp_path, "wecc", "wecc_full.dyr", models, 10, 0.01)
    peak = stabilizer_peaks(r["scenario"])
    print(f"wecc ST2CUT on EXST1 units: {np.sum(peak > 1e-3)} with max |V_SS| > 1e-3 pu, "
          f"the largest {peak.max():.3f} pu")
    assert np.sum(peak > 1e-3) >= 10
    assert r["omega_max"] > 1e-3 and r["swing_deg"] > 10
    assert r["d_omega"].max() < 1e-5 and r["d_angle"].max() < 0.01


def npcc_with_one_q_split(andes_cases, tmp_path) -> Path:
    """NPCC's raw file with its two buses of two units each (23, 54) given equal Q ranges
    and equal initial QG per bus. Several units on one PV bus share its Q in proportion to
    their Q ranges here (MATPOWER's rule) while ANDES keeps the raw QG split (its two PV
    equations on one bus leave the split to its start); with equal ranges and equal QG both
    split equally, and the machines start in the same state. The network is unchanged: a
    PV unit's QG is only a start, and the limits are not enforced."""
    lines = (andes_cases / "npcc" / "npcc.raw").read_text().split("\n")
    for src in psse_raw.generator_sources(andes_cases / "npcc" / "npcc.raw"):
        if src.bus in (23, 54):
            fields = lines[src.line - 1].split(",")
            fields[3] = " 9.8075" if src.bus == 23 else fields[3]  # QG: their mean
            fields[4], fields[5] = " 999.0", " -999.0"  # QT, QB
            lines[src.line - 1] = ",".join(fields)
    path = tmp_path / "npcc_one_q_split.raw"
    path.write_text("\n".join(lines))
    return path


def test_npcc_dyr_with_gencls_and_ieeex1_equals_andes(andes_cases, tmp_path):
    """NPCC's whole dyr (27 GENROU, 21 GENCLS, 24 IEEEX1, 29 TGOV1) with a fault that keeps
    the IEEEX1 regulators off their V_T-scaled limits, and its machines and governors alone
    (IEEEX1 left out) through a severe fault: within 1e-5 pu and 0.01 deg of ANDES. ANDES's
    Newton at 1e-8 (at 1e-10 it stalls at 1.6e-8 in the fault step)."""
    raw = npcc_with_one_q_split(andes_cases, tmp_path)
    models = {"GENROU", "GENCLS", "TGOV1", "IEEEX1"}
    whole = dyr_run_against_andes(andes_cases, tmp_path / "whole", "npcc", "npcc_full.dyr",
                                  models, 30, 0.6, raw=raw, andes_tol=1e-8)
    assert first_regulator_limit(whole["scenario"]) == np.inf
    assert whole["omega_max"] > 2e-4 and whole["swing_deg"] > 2
    assert whole["d_omega"].max() < 1e-5 and whole["d_angle"].max() < 0.01
    machines = dyr_run_against_andes(andes_cases, tmp_path / "machines", "npcc",
                                     "npcc_full.dyr", models - {"IEEEX1"}, 30, 0.01, raw=raw,
                                     andes_tol=1e-8)
    assert machines["omega_max"] > 1e-3 and machines["swing_deg"] > 10
    assert machines["d_omega"].max() < 1e-5 and machines["d_angle"].max() < 0.01


# ----------------------------------------------------------------- small files, no oracle
RAW_HEAD = "0, 100.0, {rev}, 0, 1, 60.0 / test\n title one\n title two\n"
RAW_BODY = """1,'A', 138.0,3,1,1,1,1.02,0.0
2,'B', 138.0,1,1,1,1,1.00,0.0
3,'C', 13.8,2,1,1,1,1.01,0.0
0 / end of bus
2,'1',1,1,1, 80.0, 20.0, 0.0, 0.0, 0.0, 0.0, 1
0 / end of load
2,'1',1, 0.0, 10.0
0 / end of fixed shunt
1,'1', 0.0, 0.0, 99.0, -99.0, 1.02, 0, 100.0, 0,1, 0,0, 1.0, 1, 100.0, 999.0, 0.0, 1, 1.0
3,'1', 40.0, 0.0, 99.0, -99.0, 1.01, 0, 100.0, 0,1, 0,0, 1.0, 1, 100.0, 999.0, 0.0, 1, 1.0
0 / end of generator
1, 2,'1', 0.01, 0.1, 0.02, 100, 100, 0, 0,0,0,0, 1, 1, 0, 1, 1.0
0 / end of branch
3, 2, 0,'1',1,1,1, 0, 0, 2,'T1',1, 1, 1.0
0, 0.05, 100.0
1.025, 0.0, 0.0, 100, 100, 0, 0, 0, 1.1, 0.9, 1.1, 0.9, 33, 0, 0, 0
1.0, 0.0
0 / end of transformer
{extra}0 / end of area
0 / end of two-terminal dc
0 / end of vsc dc
0 / end of impedance correction
0 / end of multi-terminal dc
0 / end of multi-section line
0 / end of zone
0 / end of inter-area transfer
0 / end of owner
{facts}0 / end of facts
0 / end of switched shunt
0 / end of gne
Q
"""


def write_raw(tmp_path, rev=33, extra="", facts=""):
    path = tmp_path / "small.raw"
    path.write_text(RAW_HEAD.format(rev=rev) + RAW_BODY.format(extra=extra, facts=facts))
    return path


def test_small_raw_case_reads_and_solves(tmp_path):
    case = load_case(write_raw(tmp_path, extra="1, 0, 0.0, 10.0, 'AREA1'\n"))
    assert (case.n_bus, case.n_gen, case.n_branch) == (3, 2, 2)
    assert case.bus["PD"][1] == 80.0 and case.bus["BS"][1] == 10.0
    # the transformer whose R1-2 line starts with '0' is read as a transformer, tap 1.025
    assert case.branch["TAP"][1] == pytest.approx(1.025)
    assert any("area data" in n for n in case.notes)
    pf = run_power_flow(case)
    assert pf.mismatch < 1e-10
    assert pf.vm[2] == pytest.approx(1.01)
    # a load's constant-current part becomes constant power at the file's VM (1.00 at bus
    # 2), its constant-admittance part a bus shunt (YQ < 0: inductive)
    path = write_raw(tmp_path)
    path.write_text(path.read_text().replace("80.0, 20.0, 0.0, 0.0, 0.0, 0.0",
                                             "80.0, 20.0, 5.0, 1.0, 3.0, -4.0"))
    zip_case = load_case(path)
    assert (zip_case.bus["PD"][1], zip_case.bus["QD"][1]) == (85.0, 21.0)
    assert (zip_case.bus["GS"][1], zip_case.bus["BS"][1]) == (3.0, 6.0)
    assert any("constant-current" in n and "[2]" in n for n in zip_case.notes)


def test_raw_version_and_malformed_fields_are_named(tmp_path):
    with pytest.raises(CaseFileError, match=r"small\.raw:1: PSS/E raw version 34"):
        load_case(write_raw(tmp_path, rev=34))
    path = write_raw(tmp_path)
    path.write_text(path.read_text().replace("0.01, 0.1, 0.02", "0.01, x1, 0.02"))
    with pytest.raises(CaseFileError, match=r"small\.raw:\d+: branch record: field 5 \(X\) is "
                       r"'x1', not a number"):
        load_case(path)
    path.write_text(RAW_HEAD.format(rev=33) + RAW_BODY.replace("1, 2,'1', 0.01", "1, 7,'1', 0.01")
                    .format(extra="", facts=""))
    with pytest.raises(CaseFileError, match=r"J = 7 is not a bus"):
        load_case(path)


def test_unsupported_raw_records_refused_or_dropped(tmp_path):
    path = write_raw(tmp_path, facts="1, 2, 1, 0, 0, 0, 0\n")
    with pytest.raises(UnsupportedRecordError, match=r"FACTS device record \(.*small\.raw:\d+\)"):
        load_case(path)
    with pytest.warns(UnsupportedRecordWarning, match=r"dropped 1 unsupported.*FACTS"):
        case = load_case(CaseSpec(str(path), drop_unsupported=True))
    assert case.n_bus == 3


M_FILE = """function mpc = tiny
% a comment with 'quotes' and mpc.baseMVA = 1
mpc.version = '2';
mpc.baseMVA = 100;
mpc.bus = [
\t1\t3\t0\t0\t0\t0\t1\t1\t0\t100\t1\t1.1\t0.9;
\t2\t1\t100\t0\t0\t0\t1\t1\t0\t100\t1\t1.1\t0.9;  % load bus
];
mpc.gen = [
\t1\t0\t0\t100\t-100\t1\t100\t1\t200\t0;
];
mpc.branch = [
\t1, 2, 0, 0.1, 0, 0, 0, 0, 0, 0, 1, -360, 360;
];
{extra}"""


def test_matpower_file_reads_and_errors_name_the_line(tmp_path):
    path = tmp_path / "tiny.m"
    path.write_text(M_FILE.format(extra="mpc.gencost = [2 0 0 3 0 1 0];\n"))
    case = load_case(path)
    assert (case.name, case.n_bus, case.n_branch) == ("tiny", 2, 1)
    assert any("gencost" in n for n in case.notes)
    pf = run_power_flow(case)
    assert pf.mismatch < 1e-10
    # another baseMVA with the same ohmic network (x in pu doubles): the same voltages
    path.write_text(M_FILE.format(extra="").replace("mpc.baseMVA = 100;", "mpc.baseMVA = 200;")
                    .replace("0, 0.1, 0", "0, 0.2, 0"))
    pf200 = run_power_flow(load_case(path))
    assert np.max(np.abs(pf200.vm - pf.vm)) < 1e-12 and np.max(np.abs(pf200.va - pf.va)) < 1e-12
    path.write_text(M_FILE.format(extra="").replace("\t1.1\t0.9;  % load", "\t0.9;  % load"))
    with pytest.raises(CaseFileError, match=r"tiny\.m:7: mpc\.bus: row of 12 values"):
        load_case(path)
    path.write_text(M_FILE.format(extra="mpc.gen(1, 2) = 10;\n"))
    with pytest.raises(CaseFileError, match=r"tiny\.m:15: unsupported statement"):
        load_case(path)
    path.write_text(M_FILE.format(extra="").replace("0.1, 0", "0.1, zz"))
    with pytest.raises(CaseFileError, match=r"tiny\.m:13: expected a number.*'zz'"):
        load_case(path)
    path.write_text(M_FILE.format(extra="mpc.dcline = [1 2 1 10 10];\n"))
    with pytest.raises(UnsupportedRecordError, match=r"mpc\.dcline row 1.*tiny\.m:16"):
        load_case(path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        load_case(CaseSpec(str(path), drop_unsupported=True))
    assert any(issubclass(w.category, UnsupportedRecordWarning) for w in caught)
    path.write_text("not a case\n")
    with pytest.raises(CaseFileError, match="not a MATPOWER case file"):
        load_case(path)


def test_dyr_errors_name_model_file_and_line(tmp_path):
    raw = write_raw(tmp_path)
    dyr = tmp_path / "small.dyr"
    dyr.write_text("1 'GENROU' 1 6.5 0.03 0.4 0.05 4 0 1.8 1.7 0.3 0.55 0.25 0.2 0.1 0.3 /\n"
                   "3 'REGCA1' 1 1 2 3\n 4 5 /\n")
    with pytest.raises(UnsupportedRecordError, match=r"dyr model REGCA1 at bus 3 id 1 \("
                       r".*small\.dyr:2\)"):
        load_case(CaseSpec(str(raw), str(dyr)))
    with pytest.warns(UnsupportedRecordWarning, match="REGCA1"):
        case = load_case(CaseSpec(str(raw), str(dyr), drop_unsupported=True))
    assert "GENROU x1" in case.notes[-1]
    dyr.write_text("1 'GENROU' 1 6.5 0.03\n")
    with pytest.raises(CaseFileError, match=r"small\.dyr:1: the record starting here never "
                       "ends"):
        load_case(CaseSpec(str(raw), str(dyr)))


def test_scenario_case_mapping(tmp_path):
    raw = write_raw(tmp_path)
    (tmp_path / "small.dyr").write_text("1 'GENCLS' 1 6.0 0.0 /\n")
    text = ("name: small\ncase: {raw: small.raw, dyr: small.dyr}\n"
            "dynamics: case118_dynamics\nh: 0.01\ndt_control: 0.01\nt_end: 1.0\n")
    (tmp_path / "s.yaml").write_text(text)
    sc = load_scenario(tmp_path / "s.yaml")
    assert isinstance(sc.case, CaseSpec) and sc.case.path == str(raw)
    # a changed copy and the scenario as a file holds it keep the case mapping
    assert sc.with_(t_end=0.5).case == sc.case
    assert yaml.safe_load(yaml.safe_dump(sc.to_document()))["case"] == {
        "raw": str(raw), "dyr": str(tmp_path / "small.dyr")}
    # a recording's scenario with a case mapping still gives the machines' inertia (COI)
    unit = {"mva": 100.0, "xd": 1.8, "xq": 1.7, "xd_p": 0.3, "xq_p": 0.55, "Td0_p": 8.0,
            "Tq0_p": 0.4}
    (tmp_path / "small_dyn.yaml").write_text(yaml.safe_dump({"units": [
        {"gen": 0, "H": 3.0, **unit}, {"gen": 1, "H": 5.0, **unit}]}))
    recorded = yaml.safe_dump({"case": {"raw": str(raw), "dyr": str(tmp_path / "small.dyr")},
                               "dynamics": str(tmp_path / "small_dyn.yaml")})
    h, why = machine_inertia(SimpleNamespace(metadata=RunMetadata(scenario_yaml=recorded),
                                             n_machines=2))
    assert why is None and h.tolist() == [3.0, 5.0]
    (tmp_path / "s.yaml").write_text(text.replace("dyr: small.dyr", "dyr: small.dyr, x: 1"))
    with pytest.raises(ScenarioError, match=r"'case\.x': unknown key"):
        load_scenario(tmp_path / "s.yaml")
    (tmp_path / "s.yaml").write_text(text.replace("small.raw", "nothing.raw"))
    with pytest.raises(ScenarioError, match=r"nothing\.raw"):
        load_scenario(tmp_path / "s.yaml")
    with pytest.raises(CaseError, match=r"not '\.txt'"):
        (tmp_path / "c.txt").write_text("x")
        load_case(tmp_path / "c.txt")



def test_scenario_case_as_a_file_path(tmp_path):
    (tmp_path / "tiny.m").write_text(M_FILE.format(extra=""))
    write_raw(tmp_path)
    for name, n_bus in (("tiny.m", 2), ("small.raw", 3)):
        (tmp_path / "s.yaml").write_text(f"name: s\ncase: {name}\ndynamics: case118_dynamics\n"
                                         "h: 0.01\ndt_control: 0.01\nt_end: 1.0\n")
        sc = load_scenario(tmp_path / "s.yaml")
        assert sc.case == str(tmp_path / name)
        assert load_case(sc.case).n_bus == n_bus
    (tmp_path / "s.yaml").write_text("name: s\ncase: {matpower: small.raw}\n"
                                     "dynamics: case118_dynamics\nh: 0.01\ndt_control: 0.01\n"
                                     "t_end: 1.0\n")
    with pytest.raises(ScenarioError, match=r"'case\.matpower': expected a \.m file"):
        load_scenario(tmp_path / "s.yaml")


# ------------------------------------------- ESST3A, ESDC2A and SEXS exciters against ANDES
def first_exciter_limit(sc) -> tuple[float, str]:
    """The first sample time at which any exciter state with an anti-windup limit (every
    bank's box_limits) sits at it, and the bank's kind; (inf, '') if none does."""
    sim = Simulator(sc)
    while not sim.done:
        sim.advance(np.zeros(sim.m))
        vt = np.hypot(*sim.model.terminal(sim.y))
        for grp in sim.model.groups:
            lo, hi = grp.bank.box_limits(None, vt[grp.units])
            xs = sim.x[grp.offset: grp.offset + grp.bank.n_states]
            if np.any((xs >= hi) | (xs <= lo)):
                return sim.t, grp.bank.KIND
    return np.inf, ""


# (case, its dyr, fault bus, the models kept): IEEE 14's four ESST3A (T_A = 0: V_R
# algebraic) and WECC's four ESST3A and eight ESDC2A (V_RMAX = 0 read as 999 on some)
EXCITER_ORACLE_CASES = (("ieee14", "ieee14.dyr", 4, ("GENROU", "TGOV1", "EXST1", "ESST3A")),
                        ("wecc", "wecc_full.dyr", 10, ("GENROU", "EXST1", "ESST3A", "ESDC2A")))


@pytest.mark.parametrize(("name", "dyr_name", "bus", "models"), EXCITER_ORACLE_CASES)
def test_esst3a_esdc2a_dyr_equals_andes(name, dyr_name, bus, models, andes_cases, tmp_path):
    """ESST3A and ESDC2A beside GENROU, EXST1 (and TGOV1 on IEEE 14); the stabilizers and
    IEEEG1 governors left out of the file both tools read. The severe fault keeps every
    anti-windup state off its limits while hard limits act: ESST3A's input clip V_IMAX on
    IEEE 14 from 0.51 s, its V_B at V_BMAX on WECC in the fault."""
    r = dyr_run_against_andes(andes_cases, tmp_path, name, dyr_name, set(models), bus, 0.01)
    assert first_exciter_limit(r["scenario"])[0] == np.inf
    assert r["omega_max"] > 1e-3 and r["swing_deg"] > 10
    assert r["d_omega"].max() < 1e-5 and r["d_angle"].max() < 0.01


def kundur_sexs_dyr(andes_cases, path: Path, e_max: float) -> Path:
    """Kundur's whole dyr with each EXDC2 record replaced by a SEXS of ANDES's
    kundur_sexs data (T_A/T_B 0.4, T_B 5 s, K 20, T_E 0.83 s, E_MIN 0) and the given
    E_MAX."""
    lines = []
    for r in read_dyr(andes_cases / "kundur" / "kundur_full.dyr"):
        if r.bus is None:
            continue
        params = ("0.4", "5.0", "20.0", "0.83", "0.0", str(e_max)) \
            if r.model.strip().upper() == "EXDC2" else r.params
        model = "SEXS" if r.model.strip().upper() == "EXDC2" else r.model
        lines.append(f"{r.bus} '{model}' {r.id} {' '.join(params)} /\n")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(lines))
    return path


def test_kundur_with_sexs_equals_andes(andes_cases, tmp_path):
    """SEXS in no shipped case: Kundur's GENROU and TGOV1 with SEXS exciters. With ANDES's
    E_MAX 5 the severe fault keeps E_FD within its limits; with E_MAX 2.2 unit 3's E_FD
    sits at its anti-windup limit from 0.56 s, and the runs still agree to the same
    tolerances."""
    models = {"GENROU", "TGOV1", "SEXS"}
    for e_max, t_lim in ((5.0, np.inf), (2.2, 0.56)):
        dyr = kundur_sexs_dyr(andes_cases, tmp_path / f"emax{e_max}" / "kundur_sexs.dyr",
                              e_max)
        r = dyr_run_against_andes(andes_cases, tmp_path / f"emax{e_max}", "kundur", dyr,
                                  models, 8, 0.01)
        at = first_exciter_limit(r["scenario"])
        print(f"kundur SEXS E_MAX {e_max}: E_FD at its limit from t = {at[0]:.2f} s")
        assert at[0] == pytest.approx(t_lim)
        assert r["omega_max"] > 1e-3 and r["swing_deg"] > 10
        assert r["d_omega"].max() < 1e-5 and r["d_angle"].max() < 0.01


def without_torque_ieeest(name: str, dyr_name: str, andes_cases, every: set[str]) -> set[str]:
    """`every` model, but IEEEST only on its units that are not on electrical torque with
    A1 = A2 = 0 (IEEE 14's one at bus 3, WECC's four): ANDES's Newton fails at the fault with
    such a unit (see the WECC stabilizer test)."""
    records = read_dyr(andes_cases / name / dyr_name)
    ieeest = [r for r in records if r.model.upper() == "IEEEST"]
    torque = {r.bus for r in ieeest if int(float(r.params[0])) == 3
              and float(r.params[2]) == float(r.params[3]) == 0.0}
    return (every - {"IEEEST"}) | {f"IEEEST@{r.bus}" for r in ieeest if r.bus not in torque}


def test_whole_ieee14_and_wecc_dyr_equal_andes(andes_cases, tmp_path):
    """Every model of IEEE 14's dyr (GENROU, TGOV1, IEEEG1, EXST1, ESST3A, ST2CUT; its two
    ANDES 'Toggle' event records left out) and of WECC's (ESDC2A too), less the IEEEST units
    ANDES cannot run (without_torque_ieeest), through a severe fault: within 1e-5 pu and
    0.01 deg of ANDES, the stabilizers acting."""
    every = {"GENROU", "TGOV1", "IEEEG1", "EXST1", "ESST3A", "ESDC2A", "IEEEST", "ST2CUT"}
    ieee14 = dyr_run_against_andes(
        andes_cases, tmp_path / "ieee14", "ieee14", "ieee14.dyr",
        without_torque_ieeest("ieee14", "ieee14.dyr", andes_cases, every), 4, 0.01)
    wecc = dyr_run_against_andes(
        andes_cases, tmp_path / "wecc", "wecc", "wecc_full.dyr",
        without_torque_ieeest("wecc", "wecc_full.dyr", andes_cases, every), 10, 0.01)
    for r in (ieee14, wecc):
        assert r["omega_max"] > 1e-3 and r["swing_deg"] > 10
        assert r["d_omega"].max() < 1e-5 and r["d_angle"].max() < 0.01
        assert stabilizer_peaks(r["scenario"]).max() > 1e-3
