"""The paper's claims (Sections V and VI), each checked on the evaluation's runs by a rule.

A claim's rule is evaluated once per configuration (reading (a)/(b) × the AEC's setting:
recommended / as printed; RNC and IEEE as in that reading); the verdict follows from where
it holds: "holds" (everywhere), "does not hold" (nowhere), "holds in reading (a) only",
"holds only with the recommended setting", or the list of configurations. Comparisons use
the resolutions of spm_analysis.ranking (docs/metrics.md): a tie within the resolution counts
as "best", "better" means by more than the resolution. A run is *stable* when it reached its
horizon without loss of synchronism (|δ_j - δ_COI| ≤ π) and, where its damping was measured,
its COI-relative speeds decay (σ_env < -SIGMA_RESOLUTION).

Longer than 500 lines because it holds the fifteen claims' rules next to the table that names
them (CLAIMS); split, a claim's wording would sit apart from the rule that judges it.
"""

from __future__ import annotations

import csv
import functools
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from aec_node.settings import flatten_settings, settings_from_dict
from spm_analysis.eig_section import equilibrium_modes
from spm_analysis.matrix import READINGS, SETTING_LABELS, Evaluation
from spm_analysis.metrics import OUTPUT_LABELS
from spm_analysis.outputs import CONTROLLER_LABELS
from spm_analysis.paper import BASELINE_SCENARIOS, STRESSED_SCENARIO
from spm_analysis.ranking import (
    MEAN_RESOLUTION,
    OS_RESOLUTION,
    RELATIVE_RESOLUTIONS,
    SIGMA_RESOLUTION,
    ZETA_RESOLUTION,
    Ranking,
    rank,
    rank_relative,
    settling_resolution,
)
from spm_analysis.summary import RunSummary
from spm_analysis.table_ii import INDEX_LABELS, of_resolution
from spm_sim.paths import docs_dir

S1, S2, S3 = (BASELINE_SCENARIOS[k] for k in ("S1", "S2", "S3"))
LARGE_DISTURBANCES = (S2, S3, STRESSED_SCENARIO)
TABLE_II_AGREEMENT = 0.75  # share of the 36 cells (a partial agreement counts half)
SIMILAR_FACTOR = 2.0  # "similar" / "slightly bigger": within this factor
PRINTED_TUNABLES = ("c1", "mu1", "mu2")  # Remark 5: "only three parameters to be tuned"
STRESS_SEARCH_CSV = "tuning/stress_search.csv"  # under docs/
# under docs/: each reading's n-1 screen with its recommended parameters (docs/screening.md;
# "The evaluation's screens" there), read from its summary.json and screen.json
SCREENS = {"a": "screening/n-1", "b": "screening/n-1-b"}
SCREEN_CCT_SHARE = 0.9  # large_disturbances: CCT not shorter than IEEE's on this share of faults


@dataclass(frozen=True)
class Check:
    """A rule's outcome in one configuration: True, False, or None (runs missing)."""

    holds: bool | None
    evidence: str


# ----------------------------------------------------------------------------- measures
def is_stable(s: RunSummary) -> bool:
    """Reached the horizon, synchronized, and (when measured) decaying."""
    if not s.synchronized:
        return False
    return s.damping is None or s.damping.sigma_env < -SIGMA_RESOLUTION


def _label(kind: str) -> str:
    return CONTROLLER_LABELS.get(kind, kind)


def _value(s: RunSummary, get: Callable[[RunSummary], float]) -> float:
    """A measure of a stable run; an unstable one ranks last (nan)."""
    return get(s) if s.synchronized else math.nan


def _damping(name: str) -> Callable[[RunSummary], float]:
    return lambda s: getattr(s.damping, name) if s.damping else math.nan


def rank_mean(trio: Mapping[str, RunSummary], output: str) -> Ranking:
    return rank_relative({k: _value(s, lambda x: x.time_means[output])
                          for k, s in trio.items()}, MEAN_RESOLUTION)


def rank_sigma(trio: Mapping[str, RunSummary]) -> Ranking:
    return rank({k: _value(s, _damping("sigma_env")) for k, s in trio.items()},
                SIGMA_RESOLUTION)


def rank_zeta_min(trio: Mapping[str, RunSummary]) -> Ranking:
    return rank({k: _value(s, _damping("slowest_zeta")) for k, s in trio.items()},
                ZETA_RESOLUTION, higher_is_better=True)


def rank_settling(trio: Mapping[str, RunSummary]) -> Ranking:
    freqs = [s.damping.freq_hz for s in trio.values()
             if s.damping and math.isfinite(s.damping.freq_hz)]
    return rank({k: _value(s, _damping("settling_s")) for k, s in trio.items()},
                settling_resolution(min(freqs)) if freqs else 0.0)


def rank_index(trio: Mapping[str, RunSummary], index: str, output: str,
               of_tolerance: float) -> Ranking:
    values = {k: _value(s, lambda x: getattr(x.indices[output], index))
              for k, s in trio.items()}
    if index == "of":
        return rank(values, of_tolerance)
    return rank_relative(values, RELATIVE_RESOLUTIONS[index])


def _fmt(value: float, unit: str = "") -> str:
    if math.isinf(value):
        return "∞" if value > 0 else "-∞"
    if math.isnan(value):
        return "n/a"
    text = f"{value:.3g}" if abs(value) >= 1e-2 or value == 0 else f"{value:.2e}"
    return text + unit


def describe(name: str, r: Ranking, unit: str = "", best: str = "best") -> str:
    """'σ_env: AEC -0.78, RNC -1.09, IEEE -0.40 (best RNC; resolution 0.02)'; best: the
    word for the first place ('highest' where the ranking is not a quality)."""
    values = ", ".join(f"{_label(k)} {_fmt(v, unit)}" for k, v in r.values.items())
    first = "=".join(_label(k) for k in r.winners) or "none"
    return f"{name}: {values} ({best} {first}; resolution {_fmt(r.tolerance, unit)})"


# ----------------------------------------------------------------------------- rules
Rule = Callable[[Evaluation, str, str], Check]
Trio = dict[str, RunSummary]  # "aec", "rnc", "none" -> that run's summary


def trio_of(ev: Evaluation, scenario: str, reading: str, setting: str) -> Trio | None:
    """The three runs of one comparison, or None when one of them is missing."""
    comp = ev.comparison(scenario, reading, setting)
    if comp is None:
        return None
    trio = {k: r.summary for k, r in comp.members.items()
            if r.summary is not None and k in ("aec", "rnc", "none")}  # plug-ins aside
    return trio if set(trio) == {"aec", "rnc", "none"} else None


TrioCheck = Callable[[Trio, Evaluation, str, str], Check]


def over_trio(scenario: str) -> Callable[[TrioCheck], Rule]:
    """A rule of the scenario's three runs: the check gets them (and the evaluation, reading,
    setting); without all three the rule says so (holds None) without calling it."""
    def wrap(check: TrioCheck) -> Rule:
        @functools.wraps(check)
        def rule(ev: Evaluation, reading: str, setting: str) -> Check:
            trio = trio_of(ev, scenario, reading, setting)
            if trio is None:
                return Check(None, f"{scenario}: not all of AEC, RNC, IEEE ran")
            return check(trio, ev, reading, setting)
        return rule
    return wrap


def all_stable(scenario: str) -> Rule:
    @over_trio(scenario)
    def rule(trio: Trio, ev: Evaluation, reading: str, setting: str) -> Check:
        parts = [f"{_label(k)} {'stable' if is_stable(s) else 'NOT stable'} (σ_env "
                 f"{_fmt(_damping('sigma_env')(s), ' 1/s')}, max |δ−δ_COI| "
                 f"{_fmt(s.max_angle_dev, ' rad')})" for k, s in trio.items()]
        return Check(all(is_stable(s) for s in trio.values()), "; ".join(parts))
    return rule


def aec_best_on_means(scenario: str, outputs: Sequence[str]) -> Rule:
    @over_trio(scenario)
    def rule(trio: Trio, ev: Evaluation, reading: str, setting: str) -> Check:
        ranks = [rank_mean(trio, o) for o in outputs]
        text = "; ".join(describe(f"{OUTPUT_LABELS[o]}^n time mean", r)
                         for o, r in zip(outputs, ranks, strict=True))
        return Check(all(r.is_best("aec") for r in ranks), text)
    return rule


@over_trio(S1)
def s1_speed(trio: Trio, ev: Evaluation, reading: str, setting: str) -> Check:
    mean, sigma = rank_mean(trio, "s_omega"), rank_sigma(trio)
    better = all(r.beats(k, "none") for r in (mean, sigma) for k in ("aec", "rnc"))
    a, b = mean.values["aec"], mean.values["rnc"]
    similar = min(a, b) > 0 and max(a, b) / min(a, b) <= SIMILAR_FACTOR
    return Check(better and similar,
                 f"{describe('S_ω^n time mean', mean)}; {describe('σ_env', sigma, ' 1/s')}; "
                 f"AEC/RNC S_ω^n ratio {_fmt(a / b if b else math.inf)}")


@over_trio(S2)
def s2_smoothest(trio: Trio, ev: Evaluation, reading: str, setting: str) -> Check:
    ranks = {"σ_env": (rank_sigma(trio), " 1/s"), "least-damped ζ": (rank_zeta_min(trio), ""),
             "settling": (rank_settling(trio), " s")}
    return Check(all(r.is_best("aec") for r, _ in ranks.values()),
                 "; ".join(describe(n, r, u) for n, (r, u) in ranks.items()))


@over_trio(S2)
def s2_beats_ieee(trio: Trio, ev: Evaluation, reading: str, setting: str) -> Check:
    sigma, zeta, settling = rank_sigma(trio), rank_zeta_min(trio), rank_settling(trio)
    holds = (sigma.beats("aec", "none") and zeta.beats("aec", "none")
             and not settling.beats("none", "aec"))
    return Check(holds, f"{describe('σ_env', sigma, ' 1/s')}; "
                        f"{describe('least-damped ζ', zeta)}; "
                        f"{describe('settling', settling, ' s')}")


@over_trio(S2)
def s2_rnc_oscillation(trio: Trio, ev: Evaluation, reading: str, setting: str) -> Check:
    tol = of_resolution(list(trio.values()), ev.settings)
    ofs = {o: rank_index(trio, "of", o, tol) for o in ("s_omega", "v_t")}
    high = all(r.values["rnc"] - max(r.values["aec"], r.values["none"]) > tol
               for r in ofs.values())
    over = rank_relative({k: _value(s, lambda x: x.max_overvoltage) for k, s in trio.items()},
                         OS_RESOLUTION, higher_is_better=True)  # a peak, as OS
    text = "; ".join(describe(f"OF of {OUTPUT_LABELS[o]}", r, " Hz", "lowest")
                     for o, r in ofs.items())
    text += "; " + describe("largest over-voltage after clearing", over, " pu", "highest")
    return Check(high and over.beats("rnc", "aec") and over.beats("rnc", "none"), text)


@over_trio(S2)
def s2_ieee_unstable(trio: Trio, ev: Evaluation, reading: str, setting: str) -> Check:
    s = trio["none"]
    text = (f"IEEE alone: {'stable' if is_stable(s) else 'NOT stable'} (σ_env "
            f"{_fmt(_damping('sigma_env')(s), ' 1/s')}, least-damped ζ "
            f"{_fmt(_damping('slowest_zeta')(s))}, max |δ−δ_COI| {_fmt(s.max_angle_dev, ' rad')})")
    stressed = trio_of(ev, STRESSED_SCENARIO, reading, setting)
    if stressed is not None:
        t = stressed["none"]
        text += (f"; on the stressed S2 data: {'stable' if is_stable(t) else 'NOT stable'} "
                 f"(σ_env {_fmt(_damping('sigma_env')(t), ' 1/s')}, least-damped ζ "
                 f"{_fmt(_damping('slowest_zeta')(t))})")
    return Check(not is_stable(s), text)


@over_trio(S3)
def s3_voltage_cost(trio: Trio, ev: Evaluation, reading: str, setting: str) -> Check:
    ranks = {(i, o): rank_index(trio, i, o, math.inf)
             for i in ("os", "sse") for o in ("v_t", "q_e", "e_fd")}
    lost = [f"{INDEX_LABELS[i]} {OUTPUT_LABELS[o]} ({'='.join(map(_label, r.winners))})"
            for (i, o), r in ranks.items() if not r.is_best("aec")]
    text = "; ".join(describe(f"{INDEX_LABELS[i]} of {OUTPUT_LABELS[o]}", r)
                     for (i, o), r in ranks.items())
    return Check(not lost, text + (f". AEC not best in: {', '.join(lost)}" if lost else ""))


@over_trio(S3)
def s3_speed(trio: Trio, ev: Evaluation, reading: str, setting: str) -> Check:
    os_rank, sigma = rank_index(trio, "os", "s_omega", math.inf), rank_sigma(trio)
    a, b = os_rank.values["aec"], os_rank.values["rnc"]
    slightly_bigger = os_rank.beats("rnc", "aec") and a <= SIMILAR_FACTOR * b
    more_stable = sigma.beats("aec", "rnc") and sigma.beats("aec", "none")
    return Check(slightly_bigger and more_stable,
                 f"{describe('OS of S_ω', os_rank)}; {describe('σ_env', sigma, ' 1/s')}")


def table_ii_agreement(ev: Evaluation, reading: str, setting: str) -> Check:
    cells = [c for sc in BASELINE_SCENARIOS.values()
             for c in ev.cells.get((sc, reading, setting), [])]
    if len(cells) < 36:
        return Check(None, f"{len(cells)} of 36 cells computed (S1-S3 not all run)")
    same = sum(bool(c.agrees) for c in cells)
    part = sum(c.partly_agrees for c in cells)
    score = (same + 0.5 * part) / len(cells)
    return Check(score >= TABLE_II_AGREEMENT,
                 f"{same} of {len(cells)} cells agree, {part} in part (score {score:.0%})")


def _aec_parameters(ev: Evaluation, reading: str, setting: str) -> dict[str, object] | None:
    """The AEC's tunables as recorded (flattened aec.* keys), None without a recording."""
    comp = ev.comparison(S2, reading, setting) or next(
        (c for c in ev.comparisons if (c.reading, c.setting) == (reading, setting)), None)
    record = comp.members.get("aec") if comp else None
    if record is None or record.run is None:
        return None
    doc = yaml.safe_load(record.run.metadata.parameters_yaml or "") or {}
    params = (doc.get("/**") or {}).get("ros__parameters") or {}
    flat = flatten_settings(settings_from_dict(params))
    return {k[4:]: v for k, v in flat.items() if k.startswith("aec.")}


def few_parameters(ev: Evaluation, reading: str, setting: str) -> Check:
    params = _aec_parameters(ev, reading, setting)
    printed = {k[4:]: v for k, v in flatten_settings().items() if k.startswith("aec.")}
    if params is None:
        return Check(None, "no AEC recording")
    changed = sorted(k for k in printed if params[k] != printed[k]
                     and k not in PRINTED_TUNABLES)
    knowledge_free = params["initial_estimates"] == "zero" and not changed
    wins, texts = [], []
    for scenario in BASELINE_SCENARIOS.values():
        trio = trio_of(ev, scenario, reading, setting)
        if trio is None:
            continue
        sigma = rank_sigma(trio)
        wins.append(sigma.beats("aec", "none"))
        texts.append(f"{scenario} σ_env AEC {_fmt(sigma.values['aec'])} vs IEEE "
                     f"{_fmt(sigma.values['none'])}")
    if not wins:
        return Check(None, "S1-S3 not run")
    setup = ("zero initial estimates, only c1, μ1, μ2 set" if knowledge_free else
             f"initial estimates {params['initial_estimates']!r} (ϑ* from the units' nominal "
             f"parameters), beyond c1, μ1, μ2 also set: {', '.join(changed) or '-'}")
    return Check(knowledge_free and all(wins),
                 f"{setup}; damps more than the IEEE exciters alone (beyond the resolution) "
                 f"in {sum(wins)} of {len(wins)} scenarios: {'; '.join(texts)}")


def lyapunov_stable(ev: Evaluation, reading: str, setting: str) -> Check:
    """(18) near the operating point: no eigenvalue of the closed loop in the right
    half-plane, with the run's setting and with the estimates at ϑ* (what (16)-(18) take as
    the true values)."""
    comp = ev.comparison(S2, reading, setting)
    record = comp.members.get("aec") if comp else None
    if record is None:
        return Check(None, "no S2 run of the AEC")
    run = equilibrium_modes(record.scenario, record.config)
    star = equilibrium_modes(record.scenario, record.config, theta_star=True)
    return Check(run.n_unstable == 0 and star.n_unstable == 0,
                 f"S2's operating point, max Re λ: {run.max_re:+.3f} 1/s with the run's "
                 f"setting ({run.n_unstable} > 0), {star.max_re:+.3f} 1/s with ϑ̂(0) = ϑ* "
                 f"({star.n_unstable} > 0)")


def large_disturbances(ev: Evaluation, reading: str, setting: str) -> Check:
    texts, stable = [], []
    for scenario in LARGE_DISTURBANCES:
        trio = trio_of(ev, scenario, reading, setting)
        if trio is None:
            continue
        stable.append(is_stable(trio["aec"]))
        texts.append(f"{scenario}: AEC {'stable' if stable[-1] else 'NOT stable'}, IEEE "
                     f"{'stable' if is_stable(trio['none']) else 'NOT stable'}")
    if not stable:
        return Check(None, "no large-disturbance scenario run")
    if setting == "recommended":
        screened, text = screen_check(reading)
        texts.append(text)
        stable.append(screened is not False)
    return Check(all(stable), "; ".join(texts))


@functools.cache
def screen_check(reading: str) -> tuple[bool | None, str]:
    """The reading's n-1 screen with its recommended parameters, against the IEEE exciters:
    holds when the AEC loses synchronism at the fixed clearing time nowhere the exciters keep
    it, and its CCT is not shorter than theirs on at least SCREEN_CCT_SHARE of the faults.
    None: not screened (the rule is then the scenarios')."""
    directory = docs_dir() / SCREENS[reading]
    try:
        definition = json.loads((directory / "screen.json").read_text())
        c = json.loads((directory / "summary.json").read_text())["aec"]
    except (OSError, KeyError, ValueError):
        return None, "n-1 screen: not run for this reading"
    expected = READINGS[reading].params
    if Path(definition["params_file"]).name != expected:
        return None, (f"n-1 screen: made with {Path(definition['params_file']).name}, not "
                      f"{expected}")
    opt = definition["options"]
    share = c["cct_not_shorter"] / max(c["faults"], 1)
    holds = c["stable_ref_not_here"] == 0 and share >= SCREEN_CCT_SHARE
    return holds, (
        f"n-1 screen (docs/{SCREENS[reading]}/report.md, {c['faults']} faults cleared by "
        f"tripping the branch): AEC's CCT at least the IEEE exciters' on "
        f"{c['cct_not_shorter']} ({100 * share:.0f} %), worst {1e3 * c['worst_diff']:+.0f} ms "
        f"({c['worst']}; the bisection's step {1e3 * opt['cct_tol']:g} ms); σ_env better on "
        f"{c['sigma_better']} of {c['damped_both']}; at {1e3 * opt['t_clear']:g} ms clearing "
        f"synchronism lost where the IEEE exciters keep it on {c['stable_ref_not_here']}")


# ----------------------------------------------------------------------------- claims
@dataclass(frozen=True)
class Claim:
    key: str
    where: str  # the paper's section
    quote: str
    rule: str  # the rule in words
    test: Rule
    figures: tuple[tuple[str, str], ...]  # (scenario, figure name) behind it
    note: str = ""  # how the claim is read, or what the rule cannot see


CLAIMS: tuple[Claim, ...] = (
    Claim("s1_stable", "V, S1", "all the three excitation models are effective to recover "
          "stable steady-state condition", "AEC, RNC and IEEE stable in S1",
          all_stable(S1), ((S1, "s_omega"), (S1, "damping"))),
    Claim("s1_voltage_cost", "V, S1 (i)", "AEC has the best voltage regulation performance "
          "with the highest accuracy and the lowest cost of control",
          "AEC best (ties count) on the time means of V_t^n, Q_e^n and E_fd^n in S1",
          aec_best_on_means(S1, ("v_t", "q_e", "e_fd")), ((S1, "v_t"), (S1, "mean_errors"))),
    Claim("s1_speed", "V, S1 (ii)", "for the rotor speed, AEC and RNC yield similar "
          "performances which are better than those of standard IEEE controllers",
          "AEC and RNC each better than IEEE on the S_ω^n time mean and on σ_env, and their "
          f"S_ω^n time means within a factor {SIMILAR_FACTOR:g} of each other",
          s1_speed, ((S1, "s_omega"), (S1, "damping"))),
    Claim("s2_smoothest", "V, S2 (i)", "the proposed AEC is able to get the smoothest and "
          "the most stable responses", "AEC best (ties count) on σ_env, on the least-damped "
          "mode's ζ and on the settling time in S2", s2_smoothest,
          ((S2, "damping"), (S2, "s_omega"))),
    Claim("s2_beats_ieee", "V, S2 (i), against the IEEE exciters only", "the proposed AEC "
          "is able to get the smoothest and the most stable responses", "AEC better than IEEE "
          "(beyond the resolution) on σ_env and on the least-damped mode's ζ, and its settling "
          "not longer", s2_beats_ieee, ((S2, "damping"), (S2, "s_omega")),
          "The claim above, restricted to the comparison with the IEEE exciters alone"),
    Claim("s2_voltage_cost", "V, S2 (i)", "regulate the voltages to their desired values in "
          "the most accurate way by the lowest costs of reactive power injection and field "
          "voltage control", "AEC best (ties count) on the time means of V_t^n, Q_e^n and "
          "E_fd^n in S2", aec_best_on_means(S2, ("v_t", "q_e", "e_fd")),
          ((S2, "v_t"), (S2, "mean_errors"))),
    Claim("s2_rnc_oscillation", "V, S2 (ii)", "the RNC cannot eliminate high-frequency "
          "oscillation and over-voltage", "RNC's OF of S_ω and of V_t above both others' by "
          "more than 1/T, and its largest bus over-voltage after clearing above both others'",
          s2_rnc_oscillation, ((S2, "v_t"), (S2, "s_omega"))),
    Claim("s2_ieee_unstable", "V, S2 (iii)", "the system controlled by IEEE AC4C/DC1C, "
          "instead, is unstable", "IEEE not stable in S2 (the stressed S2 shown alongside)",
          s2_ieee_unstable, ((S2, "damping"), (STRESSED_SCENARIO, "damping")),
          "It does not depend on the reading or the AEC's setting"),
    Claim("s3_stable", "V, S3", "all the three excitation models can ensure the stability "
          "under this multiple faults condition", "AEC, RNC and IEEE stable in S3",
          all_stable(S3), ((S3, "s_omega"), (S3, "damping"))),
    Claim("s3_voltage_cost", "V, S3 (i)", "for both the transient process and the "
          "steady-state, the AEC exhibits the most excellent post-fault voltage regulation "
          "by spending least costs for reactive power and excitation voltage",
          "AEC best (ties count) in the OS and SSE cells of V_t, Q_e and E_fd in S3",
          s3_voltage_cost, ((S3, "v_t"), (S3, "mean_errors"))),
    Claim("s3_speed", "V, S3 (ii)", "although AEC has slightly bigger amplitude of the rotor "
          "speed responses than RNC, all the output trajectories of AEC are more stable than "
          "those of RNC and IEEE controllers", "AEC's OS of S_ω above RNC's (beyond the "
          f"resolution) and at most {SIMILAR_FACTOR:g}× it, and AEC's σ_env better than RNC's "
          "and IEEE's", s3_speed, ((S3, "s_omega"), (S3, "damping")),
          "The rule's σ_env measures the speeds only; the paper's 'all output trajectories' "
          "is read through them"),
    Claim("table_ii", "V, Table II", "Table II (best controller per index, scenario and "
          "output)", f"at least {TABLE_II_AGREEMENT:.0%} of the 36 cells agree (a partial "
          "agreement counts half)", table_ii_agreement,
          tuple((s, "mean_errors") for s in BASELINE_SCENARIOS.values()),
          "The cells and their margins: the Table II section below"),
    Claim("few_parameters", "Remark 5; V (iii); VI (ii), (iv)", "it requires only local "
          "measurements and data without prior knowledge of exact SPM parameters; it "
          "includes only three parameters to be tuned", "the AEC run has zero initial "
          "estimates and no tunable set beyond c1, μ1, μ2, and damps more than the IEEE "
          "exciters alone (σ_env) in each of S1-S3", few_parameters,
          ((S2, "damping"),),
          "The recommended setting starts from nominal estimates ϑ* computed from each "
          "unit's nominal parameters: prior knowledge of nominal (not exact) values; with "
          "every parameter it is given 30 % off, offline: docs/tuning/check.csv"),
    Claim("lyapunov", "IV-B, after (18)", "the proposed control scheme is stable in the "
          "Lyapunov sense", "the closed loop linearized at S2's operating point has no "
          "eigenvalue with Re λ > 0, with the run's setting and with every estimate at ϑ*",
          lyapunov_stable, ((S2, "damping"),),
          "(18) rests on Assumption 1 (13); the plant's Ẽ_d follows Ẽ_q with the other sign "
          "(docs/controllers.md, \"Assumption 1 and ϑ2\"). The linear model follows the "
          "simulator (test_small_signal.py)."),
    Claim("large_disturbances", "VI", "is able to keep the system stable also in case of "
          "large critical disturbances", "AEC stable in S2, S3 and the stressed S2; with "
          "the recommended setting, where the reading's n-1 screen was run, no fault lost "
          "at its fixed clearing time that the IEEE exciters hold, and a CCT at least theirs "
          f"on {100 * SCREEN_CCT_SHARE:.0f} % of its faults",
          large_disturbances, tuple((s, "damping") for s in LARGE_DISTURBANCES)),
)


@dataclass
class Verdict:
    claim: Claim
    checks: dict[tuple[str, str], Check] = field(default_factory=dict)

    @property
    def text(self) -> str:
        return verdict_text(self.checks)


def config_label(reading: str, setting: str) -> str:
    return f"{READINGS[reading].title} {SETTING_LABELS[setting]}"


def verdict_text(checks: Mapping[tuple[str, str], Check]) -> str:
    """holds / does not hold / holds in reading (a) only / holds only with the recommended
    setting / holds only in <configurations> / not evaluated."""
    known = {k: c.holds for k, c in checks.items() if c.holds is not None}
    if not known:
        return "not evaluated"
    true = {k for k, v in known.items() if v}
    if len(true) == len(known):
        return "holds"
    if not true:
        return "does not hold"
    readings = sorted({r for r, _ in known})
    settings = sorted({s for _, s in known})
    for r in readings:
        if true == {k for k in known if k[0] == r}:
            return f"holds in {READINGS[r].title} only"
    for s in settings:
        if true == {k for k in known if k[1] == s}:
            return f"holds only with the {SETTING_LABELS[s]} setting" if s == "recommended" \
                else "holds only with the law as printed"
    where = [f"{READINGS[r].title} with the "
             + ("recommended setting" if s == "recommended" else "law as printed")
             for r, s in sorted(true)]
    return "holds only in " + "; ".join(where)


def evaluate_claims(ev: Evaluation) -> list[Verdict]:
    """Every claim's rule in every configuration the evaluation ran."""
    configs = [(r, s) for r in ev.readings for s in ev.aec_settings]
    verdicts = []
    for claim in CLAIMS:
        v = Verdict(claim)
        for reading, setting in configs:
            v.checks[(reading, setting)] = claim.test(ev, reading, setting)
        verdicts.append(v)
    return verdicts


# ----------------------------------------------------------------------------- first swing
def stress_search_summary(path: Path | None = None) -> list[str]:
    """What the first-swing search found (docs/tuning/stress_search.csv, offline runs)."""
    path = path or docs_dir() / STRESS_SEARCH_CSV
    with path.open() as f:
        rows = list(csv.DictReader(f))
    lost = [r for r in rows if r["synchronized"] != "True"]
    lines = [f"{len(rows)} bolted faults (scripts/tune_aec.py --study stress_search, offline, "
             f"kind {', '.join(sorted({r['kind'] for r in rows}))}, the IEEE exciters alone): "
             f"{len(rows) - len(lost)} survived, {len(lost)} lost synchronism."]
    by_fault: dict[str, list[str]] = {}
    for r in lost:
        bus, duration = _fault_of(r["scenario"])
        t_clear = 0.2 + duration
        at = float(r["diverged_at"]) if r.get("diverged_at") else math.nan
        when = ("at an unrecorded time" if math.isnan(at) else "during the fault"
                if at < t_clear - 1e-9 else f"{at - t_clear:.2f} s after clearing")
        by_fault.setdefault(f"bus {bus}", []).append(
            f"{duration:g} s: unit(s) {r['lost_machines']} {when}")
    survived = sorted({_fault_of(r["scenario"])[0] for r in rows} - {
        _fault_of(r["scenario"])[0] for r in lost})
    if survived:
        lines.append("Survived at every duration: faults at bus "
                     + ", ".join(map(str, survived)) + ".")
    lines += [f"- {bus}: {'; '.join(items)}" for bus, items in by_fault.items()]
    lines.append("The table holds the IEEE runs only; the controllers on the faults lost "
                 "soonest after clearing: docs/controllers.md, \"A stressed S2\".")
    return lines


def _fault_of(label: str) -> tuple[int, float]:
    """'fault_bus25_0.25' -> (25, 0.25): the fault's bus and duration (from 0.2 s)."""
    bus, duration = label.removeprefix("fault_bus").split("_")
    return int(bus), float(duration)
