"""Figures in the layout of the paper's Figs. 5-16 (matplotlib, Agg backend), PNG and SVG.

Per scenario and output: one panel per run with every machine's (or bus's) response and a
last panel comparing the runs' mean-error signals; the bus-voltage figures get a second
column over the post-clearing window, where the controllers differ by 0.003-0.03 pu under a
0-1 pu fault dip. Plus the mean errors of all four outputs in one figure, the decay of the
machines' COI-relative speeds (the envelope whose slope is σ_env), and per-run figures for
``analyze``. Every figure is written as PNG (DPI) and SVG (the dense line collections
rasterised inside it, so the file stays small); the PNG path is returned.
"""

from __future__ import annotations

import itertools
import logging
import re
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display; must precede pyplot
import io

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from PIL import Image

from spm_analysis.damping import coi_relative
from spm_analysis.metrics import OUTPUTS
from spm_analysis.outputs import CONTROLLER_LABELS, CONTROLLER_ORDER, OutputSeries, run_outputs
from spm_analysis.paper import paper_figure, scenario_title
from spm_analysis.run_measures import machine_inertia
from spm_sim.trajectory import Trajectory
from spm_sim.units import S_BASE_MVA

_LOG = logging.getLogger(__name__)

BASE_TEXT = f"per unit on the {S_BASE_MVA:g} MVA system base"
# Axis labels as in the paper's figures (S_ω is per unit of ω_s).
CHANNEL_LABELS = {
    "s_omega": r"$S_{\omega_j}$ (pu of $\omega_s$)",
    "v_t": r"$V_{t_l}$ (pu)",
    "q_e": rf"$Q_{{e_j}}$ (pu, {S_BASE_MVA:g} MVA)",
    "e_fd": r"$E_{fd_j}$ (pu)",
}
DEVIATION_LABELS = {  # x - x_0, x_0 the pre-disturbance value
    "s_omega": r"$S_{\omega_j}$ (pu of $\omega_s$)",
    "v_t": r"$V_{t_l} - V_{t_l 0}$ (pu)",
    "q_e": rf"$Q_{{e_j}} - Q_{{e_j 0}}$ (pu, {S_BASE_MVA:g} MVA)",
    "e_fd": r"$E_{fd_j} - E_{fd_j 0}$ (pu)",
}
MEAN_LABELS = {
    "s_omega": r"$S_\omega^n$ (pu)",
    "v_t": r"$V_t^n$ (pu)",
    "q_e": rf"$Q_e^n$ (pu, {S_BASE_MVA:g} MVA)",
    "e_fd": r"$E_{fd}^n$ (pu)",
}
# The paper's figure captions: "Relative speeds of 54 synchronous machines", ...
OUTPUT_NOUNS = {"s_omega": "relative speeds", "v_t": "voltage magnitudes",
                "q_e": "reactive powers", "e_fd": "excitation voltages"}
CHANNEL_NOUNS = {"s_omega": "machines", "v_t": "buses", "q_e": "machines", "e_fd": "machines"}
CONTROLLER_COLORS = {"aec": "tab:red", "rnc": "tab:blue", "none": "tab:green"}
ZOOMED_OUTPUTS = ("v_t",)  # outputs whose figure gets the post-clearing column
DPI = 200  # PNG
SVG_RASTER_DPI = 100  # the rasterised line collections inside the SVG


@dataclass(frozen=True)
class PlotRun:
    """A run as drawn: its trajectory, legend label and colour."""

    run: Trajectory
    label: str
    color: str | None = None
    style: str = "-"


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "run"


def by_kind(runs: Sequence[Trajectory]) -> list[PlotRun]:
    """Runs labelled by controller kind, in the paper's order (AEC, RNC, IEEE)."""
    order = {k: i for i, k in enumerate(CONTROLLER_ORDER)}
    ordered = sorted(runs, key=lambda r: (order.get(r.controller_kind, 99), r.controller_kind))
    return [PlotRun(r, CONTROLLER_LABELS.get(r.controller_kind, r.controller_kind),
                    CONTROLLER_COLORS.get(r.controller_kind)) for r in ordered]


def output_title(scenario: str, output: str, n_channels: int, qualifier: str = "") -> str:
    """'Scenario 2 (paper Fig. 9): relative speeds of 54 machines, reading (a)'."""
    fig = paper_figure(scenario, output)
    where = f" (paper Fig. {fig})" if fig else ""
    text = (f"{scenario_title(scenario)}{where}: {OUTPUT_NOUNS[output]} of {n_channels} "
            f"{CHANNEL_NOUNS[output]}")
    return text + (f", {qualifier}" if qualifier else "")


def _mark_events(ax: Axes, run: Trajectory) -> None:
    for event in run.events:
        ax.axvline(event.t, color="0.6", lw=0.6, ls="--", zorder=0)


def _window(t: np.ndarray, x: np.ndarray, t_from: float | None) -> tuple[np.ndarray, np.ndarray]:
    if t_from is None:
        return t, x
    keep = t >= t_from - 1e-9
    return t[keep], x[keep]


def draw_channels(ax: Axes, series: OutputSeries, title: str = "",
                  t_from: float | None = None, deviation: bool = False) -> None:
    """Every channel's response as one line collection (fast for 118 lines), from t_from;
    deviation: x - x_0 (the pre-disturbance value) instead of x."""
    t, x = _window(series.t, series.x - series.ref if deviation else series.x, t_from)
    finite = np.isfinite(x)
    segments = [np.column_stack([t[finite[:, j]], x[finite[:, j], j]])
                for j in range(x.shape[1])]
    colors = plt.get_cmap("viridis")(np.linspace(0, 1, max(len(segments), 1)))
    ax.add_collection(LineCollection(segments, colors=colors, linewidths=0.6, rasterized=True))
    ax.autoscale_view()
    if len(t):
        ax.set_xlim(t[0], t[-1])
    ax.set_ylabel((DEVIATION_LABELS if deviation else CHANNEL_LABELS)[series.name])
    ax.set_title(title, fontsize=9)
    ax.grid(True, lw=0.3)


def draw_mean_errors(ax: Axes, entries: Sequence[PlotRun], output: str,
                     t_from: float | None = None) -> None:
    for e in entries:
        series = run_outputs(e.run)[output]
        t, y = _window(series.t, series.mean_error, t_from)
        ax.plot(t, y, e.style, lw=1.0, color=e.color, label=e.label)
    if entries:
        _mark_events(ax, entries[0].run)
        t = entries[0].run.t
        ax.set_xlim(t_from if t_from is not None else t[0], t[-1])
    ax.set_ylabel(MEAN_LABELS[output])
    ax.legend(fontsize=7)
    ax.grid(True, lw=0.3)


def zoom_start(run: Trajectory) -> float | None:
    """Start of the post-clearing window: the last event (None for a run without events)."""
    return run.event_times()[1]


def plot_output_figure(entries: Sequence[PlotRun], output: str, path: Path,
                       title: str | None = None, subtitle: str = "") -> Path:
    """Paper layout: (a), (b), ... every channel per run, last: mean-error comparison; the
    outputs in ZOOMED_OUTPUTS get a second column over the post-clearing window."""
    n = len(entries) + (1 if len(entries) > 1 else 0)
    t_zoom = zoom_start(entries[0].run) if entries and output in ZOOMED_OUTPUTS else None
    cols = 2 if t_zoom is not None else 1
    fig, axes = plt.subplots(n, cols, figsize=(7 * cols ** 0.75, max(3.2, 2.0 * n + 0.6)),
                             sharex="col", squeeze=False)
    letters = "abcdefghij"
    for k, e in enumerate(entries):
        series = run_outputs(e.run)[output]
        panel = f"({letters[k]}) {e.label}: {series.x.shape[1]} {CHANNEL_NOUNS[output]}"
        for c, t_from in enumerate((None, t_zoom)[:cols]):
            draw_channels(axes[k, c], series,
                          panel + (": change after clearing" if c else ""), t_from,
                          deviation=bool(c))
            _mark_events(axes[k, c], e.run)
    if cols == 2:  # one scale for the zoomed channel panels: the runs compare by eye
        lows, highs = zip(*(axes[k, 1].get_ylim() for k in range(len(entries))), strict=True)
        for k in range(len(entries)):
            axes[k, 1].set_ylim(min(lows), max(highs))
    if len(entries) > 1:
        for c, t_from in enumerate((None, t_zoom)[:cols]):
            draw_mean_errors(axes[-1, c], entries, output, t_from)
            axes[-1, c].set_title(f"({letters[len(entries)]}) comparison of mean error"
                                  + (" (after clearing)" if c else ""), fontsize=9)
    for c in range(cols):
        axes[-1, c].set_xlabel("t (s)")
    if title is None and entries:
        run = entries[0].run
        n_ch = run.n_buses if output == "v_t" else run.n_machines
        title = output_title(run.scenario_name, output, n_ch)
    note = textwrap.fill(f"{subtitle + '; ' if subtitle else ''}{BASE_TEXT}", 70 * cols)
    fig.suptitle(f"{title or ''}\n{note}", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_mean_error_comparison(entries: Sequence[PlotRun], path: Path,
                               title: str | None = None) -> Path:
    """One panel per output with the runs' mean-error curves."""
    fig, axes = plt.subplots(2, 2, figsize=(9, 5.8), sharex=True)
    for ax, output in zip(axes.flat, OUTPUTS, strict=True):
        draw_mean_errors(ax, entries, output)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    if title is None and entries:
        title = f"{scenario_title(entries[0].run.scenario_name)}: mean errors"
    fig.suptitle(textwrap.fill(f"{title or ''}", 100) + f"\n{BASE_TEXT}", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def speed_envelope(run: Trajectory, window_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Centres and rms (rad/s) of the COI-relative speeds over windows of window_s from the
    last event on: the points whose log-linear slope is σ_env (spm_analysis.damping)."""
    weights, _ = machine_inertia(run)
    finite = np.isfinite(run.omega).all(axis=1) & np.isfinite(run.delta).all(axis=1)
    t, rel = run.t[finite], coi_relative(run.omega[finite], weights)
    t0 = run.event_times()[1]
    t0 = float(t[0]) if t0 is None else t0
    centres, rms = [], []
    for lo, hi in itertools.pairwise(np.arange(t0, t[-1] + 1e-9, window_s)):
        sel = (t >= lo) & (t < hi)
        if np.any(sel):
            centres.append(0.5 * (lo + hi))
            rms.append(float(np.sqrt(np.mean(rel[sel] ** 2))))
    return np.array(centres), np.array(rms)


def plot_damping(panels: Sequence[tuple[str, Sequence[PlotRun]]], path: Path,
                 title: str) -> Path:
    """Per panel (e.g. per reading): rms of |ω_j - ω_COI| over the machines, log scale, and
    its 1 s window values (σ_env is their slope)."""
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 3.8), sharey=True,
                             squeeze=False)
    for ax, (panel_title, entries) in zip(axes[0], panels, strict=True):
        for e in entries:
            weights, _ = machine_inertia(e.run)
            rel = coi_relative(e.run.omega, weights)
            ax.semilogy(e.run.t, np.sqrt(np.mean(rel ** 2, axis=1)), e.style, lw=0.6,
                        color=e.color, alpha=0.5)
            centres, rms = speed_envelope(e.run)
            ax.semilogy(centres, rms, "o" + e.style, ms=3, lw=1.2, color=e.color, label=e.label)
        if entries:
            _mark_events(ax, entries[0].run)
        ax.set_title(panel_title, fontsize=9)
        ax.set_xlabel("t (s)")
        ax.grid(True, which="both", lw=0.3)
        ax.legend(fontsize=7)
    axes[0, 0].set_ylabel(r"rms$_j$ $|\omega_j - \omega_{COI}|$ (rad/s)")
    fig.suptitle(f"{title}\nthin: instantaneous; dots: 1 s windows after the last event "
                 "(slope = σ_env)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def run_stem(run: Trajectory) -> str:
    """File-name stem of a run's figures: scenario_controller."""
    return _slug(f"{run.scenario_name}_{run.controller_kind}")


def plot_run(run: Trajectory, out_dir: Path, stem: str | None = None) -> list[Path]:
    """One figure per output of a single run (every channel), named stem_output.png."""
    stem = stem or run_stem(run)
    return [plot_output_figure(by_kind([run]), output, out_dir / f"{stem}_{output}.png")
            for output in OUTPUTS]


def plot_scenario(runs: Sequence[Trajectory], out_dir: Path) -> list[Path]:
    """The paper's four figures of one scenario plus the mean-error overview."""
    if not runs:
        return []
    entries = by_kind(runs)
    stem = _slug(runs[0].scenario_name)
    paths = [plot_output_figure(entries, output, out_dir / f"{stem}_{output}.png")
             for output in OUTPUTS]
    if len(runs) > 1:
        paths.append(plot_mean_error_comparison(entries, out_dir / f"{stem}_mean_errors.png"))
    return paths


def _save(fig: plt.Figure, path: Path) -> Path:
    """PNG at DPI (returned) and SVG next to it.

    The PNG is reduced to a 256-colour palette (no dithering: the same picture, a quarter
    of the bytes for 118 antialiased lines); the SVG keeps text, axes and mean-error curves
    as vectors and embeds the dense channel collections as SVG_RASTER_DPI images. Neither
    carries a creation date, and SVG ids are salted with a constant, so the same runs give
    the same files.
    """
    path = path.with_suffix(".png")
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI)
    buffer.seek(0)
    with Image.open(buffer) as image:
        palette = image.convert("RGB").quantize(256, method=Image.Quantize.MEDIANCUT,
                                                dither=Image.Dither.NONE)
        palette.save(path, optimize=True, dpi=(DPI, DPI))
    with matplotlib.rc_context({"svg.hashsalt": "spm_aec"}):
        fig.savefig(path.with_suffix(".svg"), dpi=SVG_RASTER_DPI, metadata={"Date": None})
    plt.close(fig)
    _LOG.info("wrote %s and its .svg", path)
    return path


def _lines(ax: Axes, t: np.ndarray, x: np.ndarray, title: str, y_label: str) -> None:
    """One line per column of x (as draw_channels draws them), titled like a layout panel."""
    colors = plt.get_cmap("viridis")(np.linspace(0, 1, max(x.shape[1], 1)))
    ax.add_collection(LineCollection([np.column_stack([t, x[:, j]]) for j in range(x.shape[1])],
                                     colors=colors, linewidths=0.6, rasterized=True))
    ax.autoscale_view()
    ax.set_xlim(t[0], t[-1])
    ax.set_title(title, fontsize=9, loc="left")
    ax.set_ylabel(y_label, fontsize=8)
    ax.grid(True, lw=0.3)


def plot_live_view(run: Trajectory, path: Path) -> Path:
    """What config/foxglove/layout.json shows of a run, drawn from its recording: the speeds
    relative to the centre of inertia, V_t, E_fd and u of every machine, the events and the
    final status (docs/live-view.md)."""
    weights, _ = machine_inertia(run)
    finite = np.isfinite(run.omega).all(axis=1)
    t = run.t[finite]
    fig = plt.figure(figsize=(11, 5.6))
    grid = fig.add_gridspec(2, 3, width_ratios=(1, 1, 0.8))
    panels = [("speeds - COI", coi_relative(run.omega[finite], weights),
               r"$\omega_j - \omega_{COI}$ (rad/s)"),
              ("V_t", run.v_t[finite], r"$V_{t_j}$ (pu)"),
              ("E_fd", run.e_fd[finite], r"$E_{fd_j}$ (pu)"),
              ("u", run.u[finite], r"$u_j$ (pu)")]
    for k, (title, x, label) in enumerate(panels):
        ax = fig.add_subplot(grid[k // 2, k % 2])
        _lines(ax, t, x, title, label)
        _mark_events(ax, run)
        if k >= 2:
            ax.set_xlabel("t (s)")
    events = fig.add_subplot(grid[0, 2])
    events.axis("off")
    events.set_title("events", fontsize=9, loc="left")
    rows = [f"{e.t:6.3f} s  {e.kind}" + (f" bus {e.bus}" if e.bus else "") for e in run.events]
    events.text(0, 1, "\n".join(rows) or "(none)", va="top", family="monospace", fontsize=8)
    status = fig.add_subplot(grid[1, 2])
    status.axis("off")
    status.set_title("status", fontsize=9, loc="left")
    status.text(0, 1, f"{len(run.t) - 1} steps, t = {run.t[-1]:g} s\n"
                + textwrap.fill(run.final_message, 44), va="top", family="monospace", fontsize=7)
    fig.suptitle(f"{scenario_title(run.scenario_name)}, {run.controller_kind}: the live "
                 "view's panels", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)
