"""The evaluation's matrix: scenarios × readings × AEC settings × controller kinds.

Two readings of where the controller's output u enters (docs/controllers.md, "AEC study"):

- (a) ``controller_es``: the controller *is* the unit's excitation system, E_fd = E_fd0 + u
  (the paper's Table I and eqs. 1-17); recommended parameters config/controllers.yaml.
- (b) ``avr_summing``: u at the summing junction of the unit's IEEE AVR (Remark 4);
  recommended parameters config/controllers_avr_summing.yaml.

The AEC runs in each reading with the recommended setting and with the paper's law as
printed (config/controllers_paper.yaml); the RNC with the reading's recommended file. Kind
``none`` (the IEEE exciters alone) is the same plant in both readings (with controller_es a
unit whose controller is none keeps its IEEE exciter: spm_sim/simulator.py), so it runs once
per scenario and enters both comparisons. A comparison is one scenario, one reading and one
AEC setting: AEC(reading, setting), RNC(reading), IEEE, and any plug-in kind asked for
(aec_node.kinds; it runs in each reading with the reading's parameters file, its section
there or its schema's defaults, and enters that reading's comparisons like the RNC).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Generic, TypeVar

from aec_node.kinds import kind_names
from spm_analysis.metrics import IndexSettings
from spm_analysis.outputs import CONTROLLER_LABELS
from spm_analysis.summary import RunSummary
from spm_analysis.table_ii import ComparisonCell
from spm_runtime.batch import LaunchJob, run_path
from spm_sim.paths import config_dir
from spm_sim.trajectory import Trajectory


@dataclass(frozen=True)
class Reading:
    key: str  # "a" | "b"
    exciter_input: str  # the scenario key's value (launcher --exciter-input)
    params: str  # the recommended parameters file, under config/
    title: str  # short, for tables and figure titles
    description: str


READINGS: dict[str, Reading] = {
    "a": Reading("a", "controller_es", "controllers.yaml", "reading (a)",
                 "the controller is the excitation system, E_fd = E_fd0 + u (Table I, "
                 "eqs. 1-17)"),
    "b": Reading("b", "avr_summing", "controllers_avr_summing.yaml", "reading (b)",
                 "u at the AVR summing junction of the IEEE exciter (Remark 4)"),
}
SETTINGS = ("recommended", "paper")
SETTING_LABELS = {"recommended": "recommended", "paper": "as printed"}
PAPER_PARAMS = "controllers_paper.yaml"  # the paper's law as printed (= the code defaults)
KINDS = ("aec", "rnc", "none")  # the paper's; plug-in kinds run when asked for
# Where u enters with kind none: the IEEE exciters alone either way.
EXCITERS_ALONE_INPUTS = ("controller_es", "avr_summing")


@dataclass(frozen=True)
class Configuration:
    """How one run of a scenario is set up: kind, reading and (AEC) setting."""

    kind: str
    reading: str | None = None  # None for kind none (the same plant in both readings)
    setting: str | None = None  # "recommended" | "paper" (RNC: recommended); None for none

    def __post_init__(self) -> None:
        if self.kind not in kind_names():
            raise ValueError(f"controller kind {self.kind!r}: expected one of the installed "
                             f"kinds {kind_names()}")
        if self.kind == "none":
            if self.reading is not None or self.setting is not None:
                raise ValueError("kind none has no reading or setting (same plant in both)")
            return
        if self.reading not in READINGS:
            raise ValueError(f"reading {self.reading!r}: expected one of {sorted(READINGS)}")
        allowed = SETTINGS if self.kind == "aec" else ("recommended",)
        if self.setting not in allowed:
            raise ValueError(f"{self.kind} setting {self.setting!r}: expected one of {allowed}")

    @property
    def tag(self) -> str:
        """File-name part after the kind: 'a_recommended', 'b_paper'; '' for none."""
        return "" if self.kind == "none" else f"{self.reading}_{self.setting}"

    @property
    def name(self) -> str:
        """'aec_a_recommended', 'none' (summaries, logs)."""
        return self.kind + (f"_{self.tag}" if self.tag else "")

    @property
    def label(self) -> str:
        """'AEC as printed (a)', 'RNC (b)', 'IEEE' (tables, legends)."""
        kind = CONTROLLER_LABELS.get(self.kind, self.kind)
        if self.kind == "none":
            return kind
        setting = f" {SETTING_LABELS[self.setting]}" if self.kind == "aec" else ""
        return f"{kind}{setting} ({self.reading})"

    @property
    def exciter_input(self) -> str | None:
        """The launcher's --exciter-input (None: the scenario's own)."""
        return READINGS[self.reading].exciter_input if self.reading else None

    @property
    def params_file(self) -> Path | None:
        """The parameters file (None: the launcher's default)."""
        if self.kind == "none":
            return None
        name = PAPER_PARAMS if self.setting == "paper" else READINGS[self.reading].params
        return config_dir() / name


def plan(scenarios: Sequence[str], readings: Sequence[str] = tuple(READINGS),
         kinds: Sequence[str] = KINDS, settings: Sequence[str] = SETTINGS
         ) -> list[tuple[str, Configuration]]:
    """(scenario, configuration) of every run, in order: per scenario IEEE first (it is
    shared), then per reading the AEC in each setting and the RNC."""
    jobs = []
    for scenario in scenarios:
        if "none" in kinds:
            jobs.append((scenario, Configuration("none")))
        for reading in readings:
            if "aec" in kinds:
                jobs += [(scenario, Configuration("aec", reading, s)) for s in settings]
            if "rnc" in kinds:
                jobs.append((scenario, Configuration("rnc", reading, "recommended")))
            jobs += [(scenario, Configuration(k, reading, "recommended")) for k in kinds
                     if k not in KINDS]
    return jobs


def recording_problems(run: Trajectory, config: Configuration) -> list[str]:
    """Why a recording is not the planned run (empty: it is): another controller kind, exciter
    input or parameters file than planned (e.g. a recording left from older defaults)."""
    problems = []
    if run.controller_kind != config.kind:
        problems.append(f"controller {run.controller_kind!r}, planned {config.kind!r}")
    recorded = run.metadata.scenario_value("exciter_input")
    expected = (EXCITERS_ALONE_INPUTS if config.exciter_input is None
                else (config.exciter_input,))
    if recorded not in expected:
        problems.append(f"exciter_input {recorded!r}, planned {' or '.join(expected)}")
    params = config.params_file
    if params is not None and run.metadata.parameters_yaml != params.read_text():
        problems.append(f"parameters differ from {params.name}")
    return problems


T = TypeVar("T")


@dataclass
class Comparison(Generic[T]):
    """One scenario, one reading, one AEC setting: its runs by kind (aec, rnc, none)."""

    scenario: str
    reading: str
    setting: str
    members: dict[str, T] = field(default_factory=dict)

    @property
    def key(self) -> tuple[str, str, str]:
        return self.scenario, self.reading, self.setting

    @property
    def title(self) -> str:
        return f"{READINGS[self.reading].title}, AEC {SETTING_LABELS[self.setting]}"


def comparisons(items: Iterable[tuple[str, Configuration, T]]) -> list[Comparison[T]]:
    """Group analysed runs into comparisons (those with at least two controllers), per
    scenario in the order given, then reading, then AEC setting."""
    items = list(items)
    groups = []
    for scenario in dict.fromkeys(sc for sc, _, _ in items):
        mine = [(c, x) for sc, c, x in items if sc == scenario]
        none = next((x for c, x in mine if c.kind == "none"), None)
        for reading in READINGS:
            rnc = next((x for c, x in mine if c.kind == "rnc" and c.reading == reading), None)
            aec = {c.setting: x for c, x in mine if c.kind == "aec" and c.reading == reading}
            plugins = {c.kind: x for c, x in mine if c.kind not in KINDS and c.reading == reading}
            settings = [s for s in SETTINGS if s in aec] or (
                ["recommended"] if rnc is not None or plugins else [])
            for setting in settings:
                members = {k: v for k, v in (("aec", aec.get(setting)), ("rnc", rnc),
                                             *plugins.items(), ("none", none))
                           if v is not None}
                if len(members) >= 2:
                    groups.append(Comparison(scenario, reading, setting, members))
    return groups


# ----------------------------------------------------------------------------- the runs
@dataclass
class RunRecord(LaunchJob):
    """One run of the evaluation: what was planned, how it went, what it gave."""

    config: Configuration = field(default_factory=lambda: Configuration("none"))
    summary: RunSummary | None = None
    run: Trajectory | None = None  # the recording as read (None: no usable recording)
    held: int = 0  # machine steps where the plant held another u than the one commanded
    max_held_du: float = 0.0  # largest |u applied - u commanded| over those

    @property
    def scenario_name(self) -> str:
        return Path(self.scenario).stem

    @property
    def has_result(self) -> bool:
        return self.summary is not None

    @property
    def outcome(self) -> str:
        """completed | diverged (a result: unstable) | failed: <why>."""
        if self.summary is not None:
            if self.summary.stable:
                if self.summary.interrupted:
                    return "interrupted"
                return "completed" if self.summary.complete else "completed (truncated file)"
            return f"diverged ({self.summary.final_state or 'non-finite'})"
        return f"failed: {self.launch_outcome}"


def plan_records(runs_dir: Path, jobs: Iterable[tuple[str, Configuration]]) -> list[RunRecord]:
    """The launcher jobs of the matrix: recordings named scenario_kind[_reading_setting]."""
    return [RunRecord(scenario, c.kind, run_path(runs_dir, scenario, c.kind, c.tag),
                      params=str(c.params_file) if c.params_file else None,
                      exciter_input=c.exciter_input, tag=c.tag, config=c)
            for scenario, c in jobs]


@dataclass
class Evaluation:
    """Everything the report is written from."""

    records: list[RunRecord]
    comparisons: list[Comparison[RunRecord]]
    cells: dict[tuple[str, str, str], list[ComparisonCell]]  # comparison key -> Table II
    # (scenario, reading or "") -> figure name (output, "mean_errors", "damping") -> PNG
    figures: dict[tuple[str, str], dict[str, Path]]
    settings: IndexSettings
    command: str
    composed: bool
    t_end: float | None
    started: str
    finished: str = ""
    runs_wall_s: float | None = None  # the batch's wall time (None: every run reused)

    def comparison(self, scenario: str, reading: str, setting: str
                   ) -> Comparison[RunRecord] | None:
        return next((c for c in self.comparisons if c.key == (scenario, reading, setting)),
                    None)

    @property
    def scenarios(self) -> list[str]:
        return list(dict.fromkeys(r.scenario_name for r in self.records))

    @property
    def readings(self) -> list[str]:
        return [k for k in READINGS if any(r.config.reading == k for r in self.records)]

    @property
    def aec_settings(self) -> list[str]:
        return [s for s in SETTINGS
                if any(r.config.kind == "aec" and r.config.setting == s for r in self.records)]
