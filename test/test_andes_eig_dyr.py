"""Small-signal analysis of PSS/E dyr dynamics (GENROU, GENCLS, TGOV1, EXDC2, IEEEX1) against
ANDES 2.0's EIG routine on the same raw and dyr files, and the linearization's own checks.

Oracle: ANDES reads the files with its own parsers and dyr mapping
(scripts/andes_eig_oracle.files_eig_spec -> scripts/andes_oracle.build_from_files), solves
its power flow to 1e-12 and runs EIG at the initialized equilibrium; the product's scenario
reads the same files with ``dynamics: dyr`` (as test_case_readers.dyr_run_against_andes does
for the time domain). Cases (DYR_EIG_CASES):
- IEEE 14's ``ieee14.dyr``, its GENROU (with saturation), TGOV1 and EXST1 records (its
  ESST3A, IEEEST, ST2CUT and IEEEG1 are not simulated yet: those units at constant E_fd,
  τ_m in both, as in test_case_readers). Machine 4's TGOV1 valve sits on V_MIN at the
  operating point (τ_m0 = V_MIN = 0.3 pu): the product refuses to linearize there, naming
  TGOV1.P_v[4]; ANDES's EIG linearizes as if the limit were not there, which is the
  product's linearization with ``require_inactive_limits=False`` (compared here);
- Kundur's ``kundur_full.dyr`` (4 GENROU, 4 EXDC2, 4 TGOV1; ANDES's Toggle record dropped:
  the file both read holds the model records only);
- NPCC's ``npcc_full.dyr`` (27 GENROU, 21 GENCLS, 24 IEEEX1, 29 TGOV1) on its raw file with
  the two-unit buses' Q split made equal (test_case_readers.npcc_with_one_q_split: otherwise
  the two tools start those machines in different states).
Required (the issue's tolerance): the 10 least-damped oscillatory modes within 1e-3 Hz and
1e-3 in damping ratio; every eigenvalue is also paired one-to-one with ANDES's
(linear_sum_assignment on |λ - μ|) and the measured differences printed (-s;
docs/small_signal.md quotes them).

Under CI (CI=true) an oracle that cannot run is a failure; elsewhere the tests skip.
"""

from __future__ import annotations

import re
from pathlib import Path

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

# (case, its dyr, the models kept, whether the raw file's two-unit buses are evened, the
# state at a non-windup limit at the operating point or None)
DYR_EIG_CASES = {
    "ieee14": ("ieee14.dyr", ("GENROU", "TGOV1", "EXST1"), False, "TGOV1.P_v[4]"),
    "kundur": ("kundur_full.dyr", ("GENROU", "EXDC2", "TGOV1"), False, None),
    "npcc": ("npcc_full.dyr", ("GENROU", "GENCLS", "IEEEX1", "TGOV1"), True, None),
    # its IEEEG1 governors and EXST1 exciters (ESST3A, ESDC2A, the stabilizers: not yet,
    # docs/small_signal.md)
    "wecc": ("wecc_full.dyr", ("GENROU", "IEEEG1", "EXST1"), False, None),
}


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
    dyr_name, models, even_q, at_limit = DYR_EIG_CASES[name]
    tmp = tmp_path_factory.mktemp(f"eig_{name}")
    raw = npcc_with_one_q_split(andes_cases, tmp) if even_q else andes_cases / name / f"{name}.raw"
    dyr = tmp / f"{name}_subset.dyr"
    write_dyr_subset(read_dyr(andes_cases / name / dyr_name), set(models), dyr)
    sc = dyr_scenario(tmp, raw, dyr, name)
    sim = Simulator(sc)
    if at_limit:  # refused, the state named; ANDES linearizes as if the limit were not there
        with pytest.raises(ValueError, match=re.escape(f"(e.g. {at_limit})")):
            linearize(sim)
    plant = linearize(sim, require_inactive_limits=at_limit is None)
    ours = modal_analysis(plant.a, plant.states, plant.n_machines, plant.machine_buses)
    out = eig_oracle.run_eig_oracle(eig_oracle.files_eig_spec(raw, dyr, sim.case, sc.load_model),
                                    tmp / "andes")
    return {"case": name, "sim": sim, "plant": plant, "ours": ours, "andes": out,
            "at_limit": at_limit}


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
    assert len(mu) == len(lam), "ANDES and the product reduce to different state counts"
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
    assert np.all(machine_of >= 0)  # every state of these files belongs to a machine
    p = np.abs(andes["left"]) * np.abs(andes["right"])  # states x modes
    p /= p.sum(axis=0)
    mu = andes["mu"]
    worst = 0.0
    for md in both["ours"].oscillatory()[:N_MODES]:
        k = int(np.argmin(np.abs(mu - md.eigenvalue)))
        theirs = np.bincount(machine_of, weights=p[:, k], minlength=sim.m)
        worst = max(worst, float(np.max(np.abs(theirs - md.machine_participation))))
    print(f"{both['case']} dyr: max |Δ machine participation| {worst:.1e}")
    assert worst < 1e-6
