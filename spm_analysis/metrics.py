"""Mean-error signals (paper Section V) and the Table II indices OS, OF, SSE (pure numpy).

The paper defines the mean errors but not the indices; the definitions used here are stated
in docs/metrics.md and configurable through :class:`IndexSettings`. Arrays are over time
along axis 0 and over machines (or buses) along axis 1; time in s, per unit on the system
base, ω in rad/s.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from spm_sim.units import OMEGA_S

_LOG = logging.getLogger(__name__)

# Outputs of the paper's evaluation, in Table II's column order.
OUTPUTS: tuple[str, ...] = ("s_omega", "v_t", "q_e", "e_fd")
OUTPUT_LABELS: dict[str, str] = {
    "s_omega": "S_ω",
    "v_t": "V_t",
    "q_e": "Q_e",
    "e_fd": "E_fd",
}
INDICES: tuple[str, ...] = ("os", "of", "sse")
SETTLED_RTOL = 1e-3  # a settled change below this fraction of the peak counts as none


# ----------------------------------------------------------------------------- mean errors
def as_2d(x: np.ndarray) -> np.ndarray:
    """Time along axis 0, channels along axis 1 (a 1-D series becomes one channel)."""
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 1:
        return arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"expected a (time, channel) array, got shape {arr.shape}")
    return arr


def relative_speed(omega: np.ndarray, omega_s: float = OMEGA_S) -> np.ndarray:
    """S_ω_j = ω_j / ω_s (ω_j the speed deviation, rad/s)."""
    return np.asarray(omega, dtype=float) / omega_s


def deviation(x: np.ndarray, ref: np.ndarray | float | None = None) -> np.ndarray:
    """x(t) - x_0 per channel; x_0 defaults to the first sample (pre-disturbance)."""
    arr = as_2d(x)
    x0 = arr[0] if ref is None else np.broadcast_to(np.asarray(ref, dtype=float), arr.shape[1:])
    return arr - x0


def mean_abs_error(x: np.ndarray, ref: np.ndarray | float | None = None,
                   online: np.ndarray | None = None) -> np.ndarray:
    """(1/N) Σ_channels |x(t) - x_0|, a series over time; online (n, channels) bool: the
    mean over the channels in service at each sample only (a tripped unit's)."""
    err = np.abs(deviation(x, ref))
    if online is None or np.all(online):
        return np.mean(err, axis=1)
    on = np.asarray(online, dtype=bool)
    return np.sum(np.where(on, err, 0.0), axis=1) / np.maximum(on.sum(axis=1), 1)


def s_omega_n(omega: np.ndarray, omega_s: float = OMEGA_S) -> np.ndarray:
    """S_ω^n(t) = (1/m) Σ_j |ω_j / ω_s| (no reference subtracted, as in the paper)."""
    return mean_abs_error(relative_speed(omega, omega_s), 0.0)


def v_t_n(bus_v: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    """V_t^n(t) = (1/b) Σ_l |V_l - V_l0|."""
    return mean_abs_error(bus_v, ref)


def q_e_n(q_e: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    """Q_e^n(t) = (1/m) Σ_j |Q_ej - Q_ej0|."""
    return mean_abs_error(q_e, ref)


def e_fd_n(e_fd: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    """E_fd^n(t) = (1/m) Σ_j |E_fdj - E_fdj0|."""
    return mean_abs_error(e_fd, ref)


# ----------------------------------------------------------------------------- indices
@dataclass(frozen=True)
class IndexSettings:
    """How OS, OF and SSE are computed (docs/metrics.md)."""

    sse_window_s: float = 1.0  # SSE: mean over the last this many seconds of the run
    os_mode: Literal["peak", "final"] = "peak"  # peak deviation, or overshoot past final value
    # OS window: after the last event (the post-disturbance response, fault cleared: the
    # fault-on dip is set by the fault, not the controller) or after the first one
    os_start: Literal["first_event", "last_event"] = "last_event"
    of_method: Literal["fft", "zero_crossing"] = "fft"
    # derivative: analyse d/dt of the detrended response (slow settling trends are
    # suppressed by f², so a small oscillation on a large trend is still found)
    of_signal: Literal["derivative", "response"] = "derivative"
    of_start: Literal["first_event", "last_event"] = "last_event"  # free response after this
    of_delay_s: float = 0.0  # skip this long after of_start (switching transients)
    of_min_cycles: float = 1.5  # a frequency needs this many periods in the window
    of_rtol: float = 1e-3  # oscillation rms below of_rtol * peak deviation counts as none
    of_atol: float = 1e-12  # ... or below this absolute rms
    of_peak_fraction: float = 0.05  # fft: a peak needs this share of the band's top power
    of_prominence: float = 10.0  # fft: ... and this ratio to the lowest power below it
    fft_oversample: int = 16  # zero padding factor of the FFT (finer peak location)

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


@dataclass(frozen=True)
class OutputIndices:
    """Indices of one output (e.g. V_t) of one run."""

    os: float  # overshoot of the mean-error signal (os_mode), output units
    of: float  # dominant oscillation frequency of the channel responses, Hz (0: none)
    sse: float  # mean of the mean-error signal over the last sse_window_s, output units
    os_max_channel: float  # the same overshoot for the worst single channel
    of_median_channel: float  # median of the per-channel dominant frequencies, Hz
    t_peak: float  # time of the mean-error peak, s

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


def _after(t: np.ndarray, t0: float) -> np.ndarray:
    mask = t >= t0 - 1e-9
    if not mask.any():
        raise ValueError(f"no samples at or after t = {t0} s (run ends at {t[-1]} s)")
    return mask


def final_window(t: np.ndarray, window_s: float) -> np.ndarray:
    """Mask of the last window_s seconds (at least the last sample)."""
    t = np.asarray(t, dtype=float)
    if window_s > t[-1] - t[0]:
        _LOG.warning("SSE window %.3g s is longer than the run (%.3g s)", window_s, t[-1] - t[0])
    mask = t >= t[-1] - window_s - 1e-9
    mask[-1] = True
    return mask


def steady_state_error(t: np.ndarray, e: np.ndarray, window_s: float = 1.0) -> float:
    """SSE: mean of a (non-negative) error signal over the last window_s seconds."""
    e = np.asarray(e, dtype=float)
    return float(np.mean(e[final_window(np.asarray(t, dtype=float), window_s)]))


def overshoot(
    t: np.ndarray,
    e: np.ndarray,
    t0: float,
    mode: Literal["peak", "final"] = "peak",
    window_s: float = 1.0,
) -> tuple[float, float]:
    """OS of an error signal e(t) >= 0 after t0 and the time of its peak.

    peak: max e(t) for t >= t0. final: max e(t) - e_final (e_final = SSE over window_s),
    i.e. how far the transient goes beyond where the response settles.
    """
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    mask = _after(t, t0)
    k = int(np.argmax(e[mask]))
    peak = float(e[mask][k])
    t_peak = float(t[mask][k])
    if mode == "final":
        peak = max(0.0, peak - steady_state_error(t, e, window_s))
    elif mode != "peak":
        raise ValueError(f"unknown overshoot mode {mode!r}")
    return peak, t_peak


def channel_overshoot(
    t: np.ndarray,
    dev: np.ndarray,
    t0: float,
    mode: Literal["peak", "final"] = "peak",
    window_s: float = 1.0,
) -> np.ndarray:
    """Per channel: peak |x - x0| after t0 (peak), or overshoot past the final value (final).

    final: x_ss = mean over the last window_s; OS = max(0, max s·(x - x_ss)) with s the
    direction of the settled change sign(x_ss - x0), or max |x - x_ss| for a channel that
    returns to its reference (|x_ss - x0| <= SETTLED_RTOL * peak |x - x0|).
    """
    t = np.asarray(t, dtype=float)
    dev = as_2d(dev)
    post = dev[_after(t, t0)]
    if mode == "peak":
        return np.max(np.abs(post), axis=0)
    if mode != "final":
        raise ValueError(f"unknown overshoot mode {mode!r}")
    x_ss = np.mean(dev[final_window(t, window_s)], axis=0)
    beyond = post - x_ss
    scale = np.max(np.abs(dev), axis=0) + 1e-300
    direction = np.sign(x_ss) * (np.abs(x_ss) > SETTLED_RTOL * scale)
    signed = np.max(direction * beyond, axis=0)
    unsigned = np.max(np.abs(beyond), axis=0)
    return np.where(direction != 0, np.maximum(signed, 0.0), unsigned)


def _detrended(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Remove a linear fit per channel (an offset or a slow drift is not an oscillation)."""
    tc = t - t.mean()
    design = np.column_stack([np.ones_like(tc), tc])
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    return y - design @ coef


def _oscillating(resid: np.ndarray, dev: np.ndarray, settings: IndexSettings) -> np.ndarray:
    rms = np.sqrt(np.mean(resid**2, axis=0))
    peak = np.max(np.abs(dev), axis=0)
    return (rms > settings.of_atol) & (rms > settings.of_rtol * peak)


def _fft_peak(t: np.ndarray, resid: np.ndarray, settings: IndexSettings) -> tuple[float, bool]:
    """Frequency (Hz) of the largest significant peak of the summed power spectrum; ok flag.

    Candidates are local maxima at or above f_min (the band edge itself never counts: a
    settling trend has a spectrum falling from there). A candidate is significant if its
    power is at least of_peak_fraction of the band's maximum and of_prominence times the
    lowest power between the band edge and it: the Hann sidelobes of a settling trend are
    local maxima too, but low and shallow (docs/metrics.md).
    """
    n = len(t)
    dt = float(np.median(np.diff(t)))
    nfft = int(2 ** np.ceil(np.log2(n * max(1, settings.fft_oversample))))
    spec = np.fft.rfft(resid * np.hanning(n)[:, None], n=nfft, axis=0)
    power = np.sum(np.abs(spec) ** 2, axis=1)
    freqs = np.fft.rfftfreq(nfft, dt)
    f_min = settings.of_min_cycles / (t[-1] - t[0])
    band = np.nonzero(freqs >= f_min)[0]
    if len(band) < 3:
        return 0.0, False
    p = power[band]
    inner = np.arange(1, len(p) - 1)
    peaks = inner[(p[inner] > p[inner - 1]) & (p[inner] >= p[inner + 1])]
    valley = np.minimum.accumulate(p)  # lowest power from the band edge up to each bin
    significant = peaks[
        (p[peaks] >= settings.of_peak_fraction * p.max())
        & (p[peaks] >= settings.of_prominence * valley[peaks])
    ]
    if len(significant) == 0:
        return 0.0, False
    k = band[significant[int(np.argmax(p[significant]))]]
    # Parabolic interpolation of log power around the peak bin.
    a, b, c = np.log(power[k - 1 : k + 2] + 1e-300)
    denom = a - 2 * b + c
    shift = 0.5 * (a - c) / denom if denom != 0 else 0.0
    return float(freqs[k] + shift * (freqs[1] - freqs[0])), True


def _zero_crossing_frequency(t: np.ndarray, y: np.ndarray, min_cycles: float) -> float:
    """Half the number of sign changes per second between the first and last crossing."""
    s = np.signbit(y)
    idx = np.nonzero(s[1:] != s[:-1])[0]
    if len(idx) < max(3, int(np.ceil(2 * min_cycles))):
        return 0.0
    # Linear interpolation of the crossing instants.
    tc = t[idx] - y[idx] * (t[idx + 1] - t[idx]) / (y[idx + 1] - y[idx])
    return float((len(tc) - 1) / (2.0 * (tc[-1] - tc[0])))


def oscillation_frequencies(
    t: np.ndarray,
    dev: np.ndarray,
    t_start: float,
    settings: IndexSettings | None = None,
) -> tuple[float, np.ndarray]:
    """Dominant frequency (Hz) of the signed channel responses after t_start, and per channel.

    The aggregate is the peak of the summed spectrum (fft) or the median over oscillating
    channels (zero_crossing); channels without oscillation give 0.
    """
    settings = settings or IndexSettings()
    t = np.asarray(t, dtype=float)
    dev = as_2d(dev)
    mask = t >= t_start + settings.of_delay_s - 1e-9
    tw, yw = t[mask], dev[mask]
    per_channel = np.zeros(dev.shape[1])
    if len(tw) < 8:  # too short a window to see any oscillation
        return 0.0, per_channel
    resid = _detrended(tw, yw)
    active = _oscillating(resid, dev, settings)
    if not active.any():
        return 0.0, per_channel
    if settings.of_signal == "derivative":
        resid = np.gradient(resid, tw, axis=0)
    elif settings.of_signal != "response":
        raise ValueError(f"unknown oscillation signal {settings.of_signal!r}")
    for j in np.nonzero(active)[0]:
        if settings.of_method == "fft":
            per_channel[j] = _fft_peak(tw, resid[:, [j]], settings)[0]
        else:
            per_channel[j] = _zero_crossing_frequency(tw, resid[:, j], settings.of_min_cycles)
    if settings.of_method == "fft":
        total, _ = _fft_peak(tw, resid[:, active], settings)
    elif settings.of_method == "zero_crossing":
        nonzero = per_channel[per_channel > 0]
        total = float(np.median(nonzero)) if len(nonzero) else 0.0
    else:
        raise ValueError(f"unknown oscillation-frequency method {settings.of_method!r}")
    return total, per_channel


def of_start_time(t_first: float, t_last: float, settings: IndexSettings) -> float:
    """Where OF's window begins (of_start); it then skips of_delay_s."""
    return t_first if settings.of_start == "first_event" else t_last


def of_window_s(t_first: float, t_last: float, t_end: float, settings: IndexSettings) -> float:
    """Length of OF's analysis window, s (its frequency resolution is 1/length)."""
    return t_end - of_start_time(t_first, t_last, settings) - settings.of_delay_s


def output_indices(
    t: np.ndarray,
    x: np.ndarray,
    ref: np.ndarray | float | None = None,
    t_first_event: float | None = None,
    t_last_event: float | None = None,
    settings: IndexSettings | None = None,
) -> OutputIndices:
    """OS, OF, SSE of one output given its channel responses x (time, channel).

    t_first_event / t_last_event: times of the first and last scenario events (None: the
    first sample). OS counts from os_start, OF from of_start (settings).

    OS and SSE are taken on the mean-error signal (1/N) Σ |x - x0|, OF on the signed
    deviations x - x0 (the mean of absolute values would double the frequency).
    """
    settings = settings or IndexSettings()
    t = np.asarray(t, dtype=float)
    dev = deviation(x, ref)
    e = np.mean(np.abs(dev), axis=1)
    t_first = float(t[0]) if t_first_event is None else float(t_first_event)
    t_last = t_first if t_last_event is None else float(t_last_event)
    t_os = t_first if settings.os_start == "first_event" else t_last
    os_value, t_peak = overshoot(t, e, t_os, settings.os_mode, settings.sse_window_s)
    os_channels = channel_overshoot(t, dev, t_os, settings.os_mode, settings.sse_window_s)
    of_value, of_channels = oscillation_frequencies(t, dev, of_start_time(t_first, t_last,
                                                                          settings), settings)
    oscillating = of_channels[of_channels > 0]
    return OutputIndices(
        os=os_value,
        of=of_value,
        sse=steady_state_error(t, e, settings.sse_window_s),
        os_max_channel=float(np.max(os_channels)),
        of_median_channel=float(np.median(oscillating)) if len(oscillating) else 0.0,
        t_peak=t_peak,
    )
