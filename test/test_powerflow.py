"""AC power flow against PYPOWER's runpf (stored oracle) and MATPOWER's published totals."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from spm_sim.case import CaseError, load_case, write_case_dir
from spm_sim.powerflow import run_power_flow

DATA = Path(__file__).parent / "data"


def _read(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(line for line in fh if not line.startswith("#")))


@pytest.fixture(scope="module")
def pf():
    return run_power_flow(load_case("case118"))


def test_case118_tables_are_complete():
    case = load_case("case118")
    assert (case.n_bus, case.n_gen, case.n_branch) == (118, 54, 186)
    assert case.bus["PD"].sum() == pytest.approx(4242.0)
    assert case.bus["QD"].sum() == pytest.approx(1438.0)


def test_bus_voltages_match_pypower_reference(pf):
    ref = _read(DATA / "case118_pf_reference.csv")
    vm = np.array([float(r["VM"]) for r in ref])
    va = np.deg2rad([float(r["VA_DEG"]) for r in ref])
    assert np.max(np.abs(pf.vm - vm)) < 1e-6
    assert np.max(np.abs(pf.va - va)) < 1e-6


def test_generator_outputs_match_pypower_reference(pf):
    ref = _read(DATA / "case118_pf_reference_gen.csv")
    assert np.allclose(pf.pg * 100, [float(r["PG_MW"]) for r in ref], atol=1e-4)
    assert np.allclose(pf.qg * 100, [float(r["QG_MVAR"]) for r in ref], atol=1e-4)


def test_matpower_published_totals(pf):
    # MATPOWER 8.1 runpf('case118') summary: slack 513.86 MW, losses 132.86 MW, Qg 795.68 MVAr
    assert pf.pg[29] * 100 == pytest.approx(513.86, abs=0.005)
    assert pf.losses_pu * 100 == pytest.approx(132.86, abs=0.005)
    assert pf.qg.sum() * 100 == pytest.approx(795.68, abs=0.005)


def test_stored_case_voltages_are_not_the_solution(pf):
    case = load_case("case118")
    assert np.max(np.abs(case.bus["VM"] - pf.vm)) > 1e-3


def test_flat_start_converges_to_same_point(pf):
    pf2 = run_power_flow(load_case("case118"), flat_start=True)
    assert np.max(np.abs(pf2.vm - pf.vm)) < 1e-9


def test_two_bus_case_known_answer(tmp_path):
    # stiff bus 1 (V=1) feeding 1 pu + j0 through x = 0.1: P = V1 V2 sin(θ12)/x, Q balance
    bus = [[1, 3, 0, 0, 0, 0, 1, 1, 0, 100, 1, 1.1, 0.9],
           [2, 1, 100, 0, 0, 0, 1, 1, 0, 100, 1, 1.1, 0.9]]
    gen = [[1, 0, 0, 100, -100, 1.0, 100, 1, 200, 0]]
    branch = [[1, 2, 0, 0.1, 0, 0, 0, 0, 0, 0, 1, -360, 360]]
    write_case_dir(tmp_path, base_mva=100, bus=np.array(bus), gen=np.array(gen),
                   branch=np.array(branch), name="two", source="test")
    r = run_power_flow(load_case(tmp_path))
    v2 = r.vm[1] * np.exp(1j * r.va[1])
    i = (1.0 - v2) / 0.1j
    assert (v2 * np.conj(i)).real == pytest.approx(1.0, abs=1e-10)
    assert (v2 * np.conj(i)).imag == pytest.approx(0.0, abs=1e-10)
    assert r.qg[0] == pytest.approx(abs(i) ** 2 * 0.1, abs=1e-10)


def test_bad_case_dir_names_file(tmp_path):
    (tmp_path / "bus.csv").write_text("BUS_I,BUS_TYPE\n1,3\n")
    with pytest.raises(CaseError, match=r"bus\.csv"):
        load_case(tmp_path)
