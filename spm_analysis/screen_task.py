"""One screening task: one contingency with one controller kind, offline (no ROS, no Dask).

    task = ScreenTask(base, contingency, "aec", parameters, ScreenOptions())
    result = screen_contingency(task)       # a flat dict: one row of the screen's dataset

What a task computes (docs/screening.md says why each default is what it is):
- the **fixed-clearing run**: the contingency starting at t_start, a fault cleared after
  t_clear, to t_end: whether synchronism holds (the simulator's own test, a rotor angle more
  than π from the centre of inertia, or a Newton failure), when it is lost and by which
  machines; the largest angle excursion; the post-fault damping of the speeds relative to the
  centre of inertia (σ_env and the least-damped mode's ζ, spm_analysis.damping's matrix pencil,
  from the last event on); voltage recovery (the lowest bus voltage after clearing, and the
  time from clearing until every bus voltage is back above V_RECOVERED and stays there); field
  effort (the mean over machines of ∫|E_fd − E_fd(0)| dt, and the largest E_fd);
- the **critical clearing time** (faults only): the largest clearing time whose run keeps
  synchronism up to cct_t_end, by bisection in cct_bracket to cct_tol. The fixed-clearing run
  is one of its points (a run is the same over [0, cct_t_end] whatever its t_end). cct is the
  largest clearing time found stable, cct_hi the smallest found unstable; `cct_censored`
  "above" when even the bracket's upper end is stable (cct = that end), "below" when even its
  lower end is unstable (cct = NaN).
A task is deterministic: the same task gives the same numbers, bit for bit, in any process.
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import functools
import hashlib
import json
import logging
import math
import os
import socket
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from aec_node.closed_loop import ControllerBank
from aec_node.kinds import assignment, assignment_kinds, plant_scenario, source_files
from aec_node.settings import settings_for_node
from spm_analysis.damping import max_coi_angle_deviation
from spm_analysis.run_measures import run_damping
from spm_sim.case import resolve_case
from spm_sim.contingencies import Contingency
from spm_sim.dynamics import case_machine_data, resolve_dynamics_path
from spm_sim.interface import MachineId, machine_names
from spm_sim.paths import software_version
from spm_sim.scenario import Scenario
from spm_sim.simulator import run
from spm_sim.trajectory import Trajectory

V_RECOVERED = 0.9  # pu: a bus voltage back above it counts as recovered
# The code whose numbers a result is: a change to any of these files changes the keys. Kind
# none runs without controller objects (simulate), so its results do not depend on aec_node:
# a change to the controllers leaves the IEEE exciters' results standing.
_PACKAGE_ROOT = Path(__file__).resolve().parents[1]
_PLANT_CODE = ("spm_sim", "spm_analysis/screen_task.py", "spm_analysis/damping.py",
               "spm_analysis/run_measures.py")
_CONTROLLER_CODE = ("aec_node",)


@dataclass(frozen=True)
class ScreenOptions:
    """How each contingency is run and measured (defaults argued in docs/screening.md)."""

    t_start: float = 0.2  # s, the disturbance starts
    t_clear: float = 0.1  # s, fixed clearing time of the damping run (6 cycles at 60 Hz)
    t_end: float = 10.0  # s, end of the fixed-clearing run (8 s of free response for σ_env)
    cct: bool = True  # search the critical clearing time of faults
    cct_t_end: float = 3.0  # s, a CCT run is stable if synchronism holds to this time
    cct_bracket: tuple[float, float] = (0.0, 0.4)  # s, clearing times searched
    cct_tol: float = 0.005  # s, bisection stops when the bracket is this narrow

    def __post_init__(self) -> None:
        lo, hi = self.cct_bracket
        problems = [
            (self.t_start > 0, f"t_start must be > 0, got {self.t_start}"),
            (self.t_clear >= 0, f"t_clear must be >= 0, got {self.t_clear}"),
            (self.t_end > self.t_start + self.t_clear,
             f"t_end {self.t_end} must come after t_start + t_clear"),
            (self.cct_t_end > self.t_start + hi,
             f"cct_t_end {self.cct_t_end} must come after t_start + the bracket's end {hi}"),
            (0 <= lo < hi, f"cct_bracket must be 0 <= lo < hi, got {self.cct_bracket}"),
            (self.cct_tol > 0, f"cct_tol must be > 0, got {self.cct_tol}"),
        ]
        for ok, message in problems:
            if not ok:
                raise ValueError(f"screen options: {message}")

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["cct_bracket"] = list(self.cct_bracket)
        return d


@dataclass(frozen=True)
class ScreenTask:
    """One contingency × one controller kind (or a per-machine assignment of kinds,
    ``aec,7=pss``) on a base scenario.

    parameters: the parsed ROS parameters file of the controllers (aec_node.settings
    read_parameters_file), each machine's section taken as the launcher takes it."""

    base: Scenario
    contingency: Contingency
    controller: str
    parameters: dict[str, Any]
    options: ScreenOptions

    @property
    def key(self) -> str:
        """What the result depends on, hashed: the base scenario (its data files' content
        too), the contingency, the controller kind, its parameters (not for kind none,
        which has none), the options, the software version and the digest of the code the
        result comes from (code_digest)."""
        identity = {
            "scenario": scenario_identity(self.base),
            "contingency": self.contingency.to_dict(),
            "controller": self.controller,
            "parameters": self.parameters if self.controller != "none" else None,
            "options": self.options.to_dict(),
            "software": software_version(),
            "code": code_digest(self.controller),
        }
        return _digest(identity)

    def settings_of(self) -> Callable[[MachineId], Any]:
        return lambda machine: settings_for_node(self.parameters, machine.controller_node)


def _digest(obj: object) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:32]


def _files_digest(paths: list[Path]) -> str:
    h = hashlib.sha256()
    for p in sorted(paths):
        h.update(str(p.relative_to(_PACKAGE_ROOT) if p.is_relative_to(_PACKAGE_ROOT)
                     else p.name).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:32]


def code_text(path: Path) -> str:
    """A module's code without its comments and docstrings (its AST): editing the words
    around the code does not change the results' keys."""
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
                and body and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree, include_attributes=False)


@functools.cache
def code_digest(controller: str = "aec") -> str:
    """Digest of the code (comments and docstrings left out) that computes a result of this
    controller kind, once per process: the plant's, the controllers' (not for kind none) and a
    plug-in kind's own modules."""
    kinds = assignment_kinds(controller)
    files = []
    for name in _PLANT_CODE + (_CONTROLLER_CODE if kinds != ["none"] else ()):
        p = _PACKAGE_ROOT / name
        files += sorted(p.rglob("*.py")) if p.is_dir() else [p]
    for kind in kinds:
        files += source_files(kind)
    h = hashlib.sha256()
    for f in files:
        h.update((str(f.relative_to(_PACKAGE_ROOT)) if f.is_relative_to(_PACKAGE_ROOT)
                  else f.name).encode())
        h.update(code_text(f).encode())
    return h.hexdigest()[:32]


def scenario_identity(sc: Scenario) -> dict[str, Any]:
    """The base scenario as far as a screen uses it (its own events, name and horizon are
    replaced by the contingency's), with the content of its case and dynamics files."""
    fields = {k: getattr(sc, k) for k in ("machine_model", "exciter_input", "load_model",
                                          "load_scale", "h", "dt_control", "solver",
                                          "measurement")}
    fields["controllers"] = {str(k): v for k, v in sc.controllers.items()
                             if k in ("settings",)}
    fields["missing_command"] = sc.runtime.get("missing_command", "hold")
    spec = resolve_case(sc.case)
    case_path = Path(spec.path)
    fields["case"] = _files_digest(
        [p for p in case_path.iterdir() if p.suffix == ".csv"] if case_path.is_dir()
        else [case_path, *([Path(spec.dyr)] if spec.dyr else [])])
    fields["dynamics"] = _files_digest([resolve_dynamics_path(sc.dynamics)])
    return fields


# ----------------------------------------------------------------------------- runs
def simulate(task: ScreenTask, t_clear: float | None, t_end: float) -> Trajectory:
    """The contingency with this clearing time, to t_end, in the offline closed loop."""
    sc = contingency_scenario(task, t_clear, t_end)
    if task.controller == "none":
        # kind none's law is u = 0 whatever it is given (aec_node.base.NoController): the
        # run holds u = 0 itself, the same numbers without 54 objects that return 0 (a
        # self-consistency test checks it)
        return run(sc, None, task.controller)
    bank = ControllerBank.build(sc, task.settings_of())
    return run(sc, bank, task.controller)


def contingency_scenario(task: ScreenTask, t_clear: float | None, t_end: float) -> Scenario:
    """The scenario a run of the task simulates: the contingency on the base scenario, every
    machine with the task's controller kind (any installed kind; plug-in kinds go through
    ControllerBank like aec and rnc), or each its own (a per-machine assignment,
    aec_node.kinds.assignment: a mixed grid)."""
    sc = task.contingency.scenario(task.base, task.options.t_start, t_clear, t_end)
    return plant_scenario(sc.with_controller_kinds(assignment(task.controller,
                                                              _n_machines(sc))))


def _n_machines(sc: Scenario) -> int:
    return len(case_machine_data(sc.case, sc.dynamics))


def stable_until(traj: Trajectory, t: float) -> bool:
    """Synchronism held (no divergence) up to time t."""
    return traj.diverged is None or traj.diverged["t"] > t + 1e-9


@dataclass
class CctSearch:
    cct: float = math.nan
    cct_hi: float = math.nan
    censored: str = ""
    runs: int = 0
    critical_machine: str = ""  # the first machine to lose synchronism at cct_hi
    simulated_s: float = 0.0


@contextlib.contextmanager
def quiet_runs() -> Iterator[None]:
    """A screen makes thousands of runs, many of them unstable on purpose: the plant's and
    the controllers' per-run warnings (loss of synchronism, rejected samples) are results
    here, kept in the row, not log lines."""
    loggers = [logging.getLogger(name) for name in ("spm_sim", "aec_node")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def critical_clearing_time(task: ScreenTask, known: dict[float, Trajectory]) -> CctSearch:
    """Bisection for the largest stable clearing time on the grid lo + k·cct_tol of the
    bracket (so a CCT reads as a round number of ms); `known` holds runs already made
    (clearing time -> trajectory), used where they fall on the grid inside the bracket."""
    opt = task.options
    lo_t, hi_t = opt.cct_bracket
    n = max(1, math.ceil((hi_t - lo_t) / opt.cct_tol - 1e-9))

    def clearing(k: int) -> float:
        return min(hi_t, round(lo_t + k * opt.cct_tol, 9))

    out = CctSearch()
    runs = {_grid_index(tc, lo_t, opt.cct_tol, n): traj for tc, traj in known.items()}
    runs.pop(None, None)

    def stable(k: int) -> bool:
        if k not in runs:
            runs[k] = simulate(task, clearing(k), opt.cct_t_end)
            out.runs += 1
            out.simulated_s += float(runs[k].t[-1])
        return stable_until(runs[k], opt.cct_t_end)

    lo, hi = 0, n
    for k in sorted(k for k in runs if 0 < k < n):  # a known run narrows the bracket first
        if stable(k):
            lo = k
        else:
            hi = k
            break
    if hi == n and stable(n):
        out.cct, out.censored = clearing(n), "above"
        return out
    if lo == 0 and not stable(0):
        out.cct_hi, out.censored = clearing(0), "below"
        out.critical_machine = _first_lost(runs[0])
        return out
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if stable(mid):
            lo = mid
        else:
            hi = mid
    out.cct, out.cct_hi = clearing(lo), clearing(hi)
    out.critical_machine = _first_lost(runs[hi])
    return out


def _grid_index(tc: float, lo: float, tol: float, n: int) -> int | None:
    k = round((tc - lo) / tol)
    return k if 0 <= k <= n and abs(lo + k * tol - tc) < 1e-9 else None


def _first_lost(traj: Trajectory) -> str:
    d = traj.diverged
    return machine_names(d["machines"][:1])[0] if d and d["machines"] else ""


# ----------------------------------------------------------------------------- measures
def voltage_recovery(traj: Trajectory, t_cleared: float) -> tuple[float, float]:
    """(lowest bus voltage after t_cleared, s from t_cleared until every bus is above
    V_RECOVERED for the rest of the run; NaN if never)."""
    after = traj.t > t_cleared + 1e-9
    if not np.any(after):
        return math.nan, math.nan
    v_min = np.min(traj.bus_v[after], axis=1)
    low = np.flatnonzero(v_min < V_RECOVERED)
    if not len(low):
        return float(v_min.min()), 0.0
    last_low = low[-1]
    if last_low == len(v_min) - 1:
        return float(v_min.min()), math.nan
    return float(v_min.min()), float(traj.t[after][last_low + 1] - t_cleared)


def field_effort(traj: Trajectory) -> tuple[float, float]:
    """(mean over machines of ∫|E_fd − E_fd(0)| dt, pu·s; largest E_fd, pu)."""
    dev = np.abs(traj.e_fd - traj.e_fd[0])
    if len(traj.t) < 2:
        return 0.0, float(np.max(traj.e_fd))
    integral = np.sum(0.5 * (dev[1:] + dev[:-1]) * np.diff(traj.t)[:, None], axis=0)
    return float(np.mean(integral)), float(np.max(traj.e_fd))


def fixed_clearing_measures(task: ScreenTask, traj: Trajectory) -> dict[str, Any]:
    opt = task.options
    weights = np.asarray(case_machine_data(task.base.case, task.base.dynamics).H, dtype=float)
    n = len(traj.t)
    d = traj.diverged
    out: dict[str, Any] = {
        "stable": d is None,
        "t_loss": d["t"] if d else math.nan,
        "loss_machines": ",".join(machine_names(d["machines"][:5])) if d else "",
        "loss_reason": d["reason"] if d else "",
        "max_angle_dev_deg": math.degrees(max_coi_angle_deviation(
            traj.delta[:n], weights, traj.machines_online()[:n])),
    }
    damping = None
    if d is None:
        damping, _why = run_damping(traj, n, weights)
    out.update({
        "sigma_env": damping.sigma_env if damping else math.nan,
        "zeta_min": damping.slowest_zeta if damping else math.nan,
        "f_zeta_min_hz": damping.slowest_freq_hz if damping else math.nan,
        "f_dominant_hz": damping.freq_hz if damping else math.nan,
        "settling_s": damping.settling_s if damping else math.nan,
    })
    t_cleared = opt.t_start + (opt.t_clear if task.contingency.is_fault else 0.0)
    out["v_min_post"], out["v_recovery_s"] = voltage_recovery(traj, t_cleared)
    out["efd_effort"], out["efd_max"] = field_effort(traj)
    out["u_max_abs"] = float(np.max(np.abs(traj.u))) if traj.u.size else 0.0
    return out


# ----------------------------------------------------------------------------- the task
def screen_contingency(task: ScreenTask) -> dict[str, Any]:
    """The task's result row (RESULT_COLUMNS of spm_analysis.screen_store). A bug or a data
    problem inside a run is a result with `error` set (the screen goes on; a resumed screen
    computes it again), never an exception."""
    t_cpu = time.process_time()
    t_wall = time.perf_counter()
    c, opt = task.contingency, task.options
    row: dict[str, Any] = {
        "key": task.key, "scenario": task.base.name, "contingency": c.id,
        "contingency_kind": c.kind, "description": c.description,
        "controller": task.controller, "is_fault": c.is_fault,
        "options": json.dumps(opt.to_dict(), sort_keys=True),
        "software_version": software_version(), "error": "",
    }
    try:
        with quiet_runs():
            row.update(_run_and_measure(task))
    except Exception as exc:  # a result row says what failed (see the docstring)
        row["error"] = f"{type(exc).__name__}: {exc}"
    row.update({"cpu_s": time.process_time() - t_cpu, "wall_s": time.perf_counter() - t_wall,
                "worker": f"{socket.gethostname()}:{os.getpid()}"})
    return row


def _run_and_measure(task: ScreenTask) -> dict[str, Any]:
    c, opt = task.contingency, task.options
    fixed = simulate(task, opt.t_clear if c.is_fault else None, opt.t_end)
    out = fixed_clearing_measures(task, fixed)
    simulated = float(fixed.t[-1])
    search = CctSearch()
    if c.is_fault and opt.cct:
        search = critical_clearing_time(task, {opt.t_clear: fixed})
        simulated += search.simulated_s
    out.update({"cct": search.cct, "cct_hi": search.cct_hi, "cct_censored": search.censored,
                "cct_runs": search.runs, "critical_machine": search.critical_machine,
                "simulated_s": simulated})
    return out
