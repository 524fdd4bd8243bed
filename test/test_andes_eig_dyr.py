"""Small-signal analysis of PSS/E dyr dynamics (GENROU, GENCLS, TGOV1, IEEEG1, EXDC2, IEEEX1,
EXST1, ESST3A, ESDC2A, ST2CUT) against ANDES 2.0's EIG routine on the same raw and dyr
files, and the linearization's own checks.

Oracle: ANDES reads the files with its own parsers and dyr mapping
(scripts/andes_eig_oracle.files_eig_spec -> scripts/andes_oracle.build_from_files), solves
its power flow to 1e-12 and runs EIG at the initialized equilibrium; the product's scenario
reads the same files with ``dynamics: dyr`` (as test_case_readers.dyr_run_against_andes does
for the time domain). Cases (DYR_EIG_CASES):
- IEEE 14's ``ieee14.dyr``, its GENROU (with saturation), TGOV1 and EXST1 records, and its
  whole file less its IEEEST (``ieee14_whole``). Machine 4's TGOV1 valve sits on V_MIN at
  the operating point (τ_m0 = V_MIN = 0.3 pu): the product refuses to linearize there,
  naming TGOV1.P_v[4]; ANDES's EIG linearizes as if the limit were not there, which is the
  product's linearization with ``require_inactive_limits=False`` (compared here);
- Kundur's ``kundur_full.dyr`` (4 GENROU, 4 EXDC2, 4 TGOV1; ANDES's Toggle record dropped:
  the file both read holds the model records only);
- NPCC's ``npcc_full.dyr`` (27 GENROU, 21 GENCLS, 24 IEEEX1, 29 TGOV1) on its raw file with
  the two-unit buses' Q split made equal (test_case_readers.npcc_with_one_q_split: otherwise
  the two tools start those machines in different states);
- WECC's ``wecc_full.dyr``: GENROU, IEEEG1, EXST1, and the whole file less its IEEEST
  (``wecc_whole``).
With ESST3A, ANDES's analytic Jacobian lacks the compound source's dependence on the stator
(up to 3.5 left at 0): its EIG there runs on that Jacobian with ESST3A's rows from central
differences of its own residual (andes_eig_oracle._eig_with_fd_rows). The IEEEST of these
files (τ_e input, A1 = A2 = 0) is left out: docs/small_signal.md says what is known of it.
Required (the issue's tolerance): the 10 least-damped oscillatory modes within 1e-3 Hz and
1e-3 in damping ratio; every eigenvalue is also paired one-to-one with ANDES's
(linear_sum_assignment on |λ - μ|) and the measured differences printed (-s;
docs/small_signal.md quotes them).

Under CI (CI=true) an oracle that cannot run is a failure; elsewhere the tests skip.
"""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest
import yaml
from conftest import load_script
from test_andes_eig import mode_differences, paired
from test_case_readers import machine_id, npcc_with_one_q_split, write_dyr_subset

from spm_sim import psse_raw
from spm_sim.psse_dyr import read_dyr
from spm_sim.scenario import load_scenario
from spm_sim.simulator import Simulator
from spm_sim.small_signal import linearize, modal_analysis

FREQ_TOL_HZ = 1e-3
ZETA_TOL = 1e-3
N_MODES = 10

eig_oracle = load_script("andes_eig_oracle")

class DyrEigCase(NamedTuple):
    dyr: str
    models: tuple[str, ...]  # the records kept
    even_q: bool = False  # the raw file's two-unit buses evened (NPCC)
    at_limit: str | None = None  # the state at a non-windup limit at the operating point
    # ANDES models whose Jacobian rows its EIG takes from central differences of its own
    # residual (andes_eig_oracle._eig_with_fd_rows: ESST3A's analytic rows leave out the
    # stator)
    fd_rows: tuple[str, ...] = ()
    extra: int = 0  # states ANDES has beyond ours
    ieeest_filter: tuple[str, ...] = ()  # IEEEST's A1, A2, ... in place of the file's


WHOLE_IEEE14 = ("GENROU", "TGOV1", "EXST1", "ESST3A", "IEEEG1", "ST2CUT")
DYR_EIG_CASES = {
    "ieee14": DyrEigCase("ieee14.dyr", ("GENROU", "TGOV1", "EXST1"), at_limit="TGOV1.P_v[4]"),
    "kundur": DyrEigCase("kundur_full.dyr", ("GENROU", "EXDC2", "TGOV1")),
    "npcc": DyrEigCase("npcc_full.dyr", ("GENROU", "GENCLS", "IEEEX1", "TGOV1"), even_q=True),
    "wecc": DyrEigCase("wecc_full.dyr", ("GENROU", "IEEEG1", "EXST1")),
    # IEEE 14's whole dyr less its IEEEST: ANDES has a bus-frequency meter (BusFreq, two
    # states) per stabilizer bus, which no stabilizer of the file reads
    "ieee14_whole": DyrEigCase("ieee14.dyr", WHOLE_IEEE14, at_limit="TGOV1.P_v[4]",
                               fd_rows=("ESST3A",), extra=4),
    # the same with its IEEEST, whose zero A1 ... A4 are given values: with them zero ANDES's
    # second-order blocks make its g_y singular (docs/small_signal.md)
    "ieee14_ieeest": DyrEigCase("ieee14.dyr", (*WHOLE_IEEE14, "IEEEST"),
                                at_limit="TGOV1.P_v[4]", fd_rows=("ESST3A",), extra=6,
                                ieeest_filter=("0.1", "0.01", "0.05", "0.005")),
    # WECC's whole dyr less its IEEEST: ANDES's 25 meters and the T_R lag its ESDC2A builds
    # and does not read (docs/cases.md), one per unit (8)
    "wecc_whole": DyrEigCase("wecc_full.dyr", ("GENROU", "IEEEG1", "EXST1", "ESST3A", "ESDC2A",
                                               "ST2CUT"), fd_rows=("ESST3A",), extra=2 * 25 + 8),
}


def with_ieeest_filter(records, values: tuple[str, ...]):
    """The records with each IEEEST's A1, A2, ... (after MODE, BUSR) set to values."""
    return [replace(r, params=r.params[:2] + values + r.params[2 + len(values):])
            if r.model.upper() == "IEEEST" else r for r in records]


def dyr_scenario(tmp_path: Path, raw: Path, dyr: Path, name: str):
    """A scenario on the raw and dyr files: dyr dynamics, the exciters in the loop, constant
    impedance loads (ANDES's PQ converted to impedance, as in the time-domain oracle)."""
    (tmp_path / "s.yaml").write_text(yaml.safe_dump({
        "name": f"{name}_dyr_eig", "case": {"raw": str(raw), "dyr": str(dyr)},
        "dynamics": "dyr", "exciter_input": "avr_summing",
        "load_model": {"kind": "impedance"}, "h": 0.01, "dt_control": 0.01, "t_end": 1.0,
        "controllers": {"default": "none"}, "events": []}))
    return load_scenario(tmp_path / "s.yaml")


@pytest.fixture(scope="module")
def andes_cases(andes_ready):
    return load_script("andes_pf_oracle").andes_case_dir()


@pytest.fixture(scope="module", params=list(DYR_EIG_CASES))
def both(request, andes_cases, tmp_path_factory) -> dict:
    name = request.param
    case = DYR_EIG_CASES[name]
    at_limit, fd_rows = case.at_limit, case.fd_rows
    grid = name.split("_")[0]
    tmp = tmp_path_factory.mktemp(f"eig_{name}")
    raw = (npcc_with_one_q_split(andes_cases, tmp) if case.even_q
           else andes_cases / grid / f"{grid}.raw")
    dyr = tmp / f"{name}_subset.dyr"
    records = with_ieeest_filter(read_dyr(andes_cases / grid / case.dyr), case.ieeest_filter)
    write_dyr_subset(records, set(case.models), dyr)
    sc = dyr_scenario(tmp, raw, dyr, name)
    sim = Simulator(sc)
    if at_limit:  # refused, the state named; ANDES linearizes as if the limit were not there
        with pytest.raises(ValueError, match=re.escape(f"(e.g. {at_limit})")):
            linearize(sim)
    plant = linearize(sim, require_inactive_limits=at_limit is None)
    ours = modal_analysis(plant.a, plant.states, plant.n_machines, plant.machine_buses)
    out = eig_oracle.run_eig_oracle(eig_oracle.files_eig_spec(raw, dyr, sim.case, sc.load_model,
                                                              fd_rows), tmp / "andes")
    if fd_rows:  # what the central differences changed in ANDES's Jacobian (-s)
        print(f"{name}: ANDES's {', '.join(fd_rows)} Jacobian rows changed by up to "
              f"{float(out['fd_rows_max_change']):.2f}")
    return {"case": name, "sim": sim, "plant": plant, "ours": ours, "andes": out,
            "at_limit": at_limit, "extra": case.extra}


def test_both_at_the_same_equilibrium(both):
    assert float(both["andes"]["init_residual"]) < 1e-8
    assert both["plant"].max_f < 1e-8
    limits = both["plant"].limits
    assert limits.n_limited > 0 and limits.n_at_limit == (1 if both["at_limit"] else 0)


def test_least_damped_oscillatory_modes_match_andes(both):
    modes = both["ours"].oscillatory()[:N_MODES]
    mu = both["andes"]["mu"]
    # IEEE 14's 40 states have 7 oscillatory modes: all of them there
    assert len(modes) == min(N_MODES, int(np.sum(mu.imag > 1e-5)))
    f_andes, zeta_andes, df, dz = mode_differences(modes, mu)
    for md, fa, za in zip(modes, f_andes, zeta_andes, strict=True):
        print(f"  {md.freq_hz:.5f} Hz ζ {md.damping_ratio:.5f} | ANDES {fa:.5f} Hz ζ {za:.5f}"
              f"  ({md.top_states[0]['state']})")
    print(f"{both['case']} dyr: {len(modes)} least-damped oscillatory modes, max |Δf| "
          f"{df.max():.1e} Hz, max |Δζ| {dz.max():.1e}")  # docs/small_signal.md quotes these
    assert df.max() < FREQ_TOL_HZ and dz.max() < ZETA_TOL, (df.max(), dz.max())


def test_every_eigenvalue_matches_andes(both):
    lam = both["ours"].eigenvalues
    mu = both["andes"]["mu"]
    print(f"{both['case']} dyr: {len(lam)} eigenvalues (ANDES {len(mu)})")
    assert len(mu) == len(lam) + both["extra"], "ANDES and the product reduce to different " \
        "state counts"
    err = np.abs(paired(lam, mu) - lam) / np.maximum(1.0, np.abs(lam))
    worst = int(np.argmax(err))
    print(f"{both['case']} dyr: max |Δλ|/max(1, |λ|) {err.max():.1e} (at λ = "
          f"{lam[worst]:.4f})")
    assert err.max() < 1e-6


def test_participation_of_machines_matches_andes(both):
    """Machine participation of the 10 least-damped oscillatory modes against ANDES's own
    eigenvectors (|w_ik| |v_ki| normalized per mode), each ANDES state given to its machine
    by bus and PSS/E id (an exciter's and governor's through its machine): the product's
    per-machine sums come from each bank's own state bookkeeping."""
    andes = both["andes"]
    sim = both["sim"]
    raw = Path(sim.scenario.case.path)
    sources = psse_raw.generator_sources(raw)
    ours_of = {f"{sources[g].bus}/{machine_id(sources[g].id)}": j
               for j, g in enumerate(sim.dyn.gen_rows)}
    owner = [str(o).partition("/") for o in andes["x_machine"]]
    machine_of = np.array([ours_of.get(f"{bus}/{machine_id(pid)}", -1) if bus else -1
                           for bus, _, pid in owner])
    # every state of these files belongs to a machine, but the bus-frequency meters ANDES
    # adds for its stabilizers (none of the files' stabilizers reads them)
    mine = machine_of >= 0
    assert all(str(n).split()[-2] == "BusFreq" for n in andes["x_name"][~mine])
    p = np.abs(andes["left"]) * np.abs(andes["right"])  # states x modes
    p /= p.sum(axis=0)
    mu = andes["mu"]
    worst = 0.0
    for md in both["ours"].oscillatory()[:N_MODES]:
        k = int(np.argmin(np.abs(mu - md.eigenvalue)))
        assert p[~mine, k].sum() < 1e-9  # the meters take no part in the mode
        theirs = np.bincount(machine_of[mine], weights=p[mine, k], minlength=sim.m)
        worst = max(worst, float(np.max(np.abs(theirs - md.machine_participation))))
    print(f"{both['case']} dyr: max |Δ machine participation| {worst:.1e}")
    # WECC's whole file: 1.6e-6 measured (the same with a central-difference step of 1e-5:
    # not that step's error; its eigenvalues agree to 7.7e-7)
    assert worst < (1e-5 if both["case"] == "wecc_whole" else 1e-6)
