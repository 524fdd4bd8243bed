"""Damping of a multi-channel free response: modes (f, damping ratio), settling, synchronism.

Plain numpy/scipy on plain arrays: ``t`` (n,) uniformly sampled, ``y`` (n, m) with one channel
per column (e.g. the machines' speeds relative to their centre of inertia after the last
disturbance). No ROS, no project types.

Modes: the multi-channel **matrix pencil** method. The response is modelled as a sum of damped
exponentials y_c(k) = Σ_i R_ci z_i^k with poles z_i = exp(s_i Δt) common to all channels; the
poles are the eigenvalues of the pencil built from the dominant right singular vectors of the
channels' stacked Hankel matrices:
  Y. Hua, T. K. Sarkar, "Matrix pencil method for estimating parameters of exponentially
  damped/undamped sinusoids in noise", IEEE Trans. Acoustics, Speech, Signal Processing 38(5),
  814-824, 1990 (the method, SVD-filtered form);
  L. Crow, A. Singh, "The matrix pencil for power system modal extraction", IEEE Trans. Power
  Systems 20(1), 501-502, 2005 (its use on power-system swings, several signals at once).
Then s_i = ln(z_i)/Δt = σ_i ± jω_i, f_i = ω_i/2π, damping ratio ζ_i = -σ_i/|s_i|, and the
residues R_ci by linear least squares on the Vandermonde matrix of the poles.
(pydmd's Hankel-DMD computes the same pencil; it is not used so as not to add a dependency for
one SVD and one eigenvalue problem, both scipy.linalg.)

Decimation: before the pencil the channels are averaged over blocks of q samples and taken
every q-th sample. A moving average is a linear time-invariant filter: applied to a sum of
damped exponentials it changes the residues only, so the decimated poles are exactly z_i^q
(no bias on σ or f), while the pencil's poles move away from z = 1 (better conditioned) and the
Hankel matrices shrink by q². Modes above the decimated Nyquist frequency alias (attenuated by
the average); choose ``rate_hz`` above twice the highest frequency of interest.

Envelope decay: the slope of the log rms (over channels and 1 s windows) against time, a
mode-free measure of how fast the whole response dies out. Settling time: the first time
after which every channel stays within a band, stated either absolutely or as a fraction of
the largest |y| in the window. Synchronism: the largest rotor angle deviation from the
inertia-weighted centre of angle stays below a limit (π rad by default, the simulator's own
loss-of-synchronism test).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass

import numpy as np
import scipy.linalg

DEFAULT_RATE_HZ = 20.0  # decimated sample rate: electromechanical and exciter modes < 5 Hz
DEFAULT_SVD_RTOL = 1e-3  # singular values below this fraction of the largest are noise
DEFAULT_MAX_ORDER = 30  # at most this many poles (complex pairs count twice)


@dataclass(frozen=True)
class Mode:
    """One oscillatory (f > 0) or real (f = 0) mode of the fitted response."""

    freq_hz: float
    sigma: float  # real part of s, 1/s (negative = decaying)
    zeta: float  # damping ratio -σ/|s| (1 for a decaying real mode, -1 growing)
    amplitude: float  # Σ over channels of the mode's peak amplitude at the window start

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class ModalFit:
    """Result of :func:`matrix_pencil`."""

    modes: tuple[Mode, ...]  # oscillatory and real modes, largest amplitude first
    order: int  # number of poles kept (pairs count twice)
    dt: float  # sample period the pencil used (after decimation), s
    fit_error: float  # rms(y - fit) / rms(y) over the window

    def oscillatory(self, f_min: float = 0.0, f_max: float = math.inf) -> tuple[Mode, ...]:
        """Modes with f_min <= f <= f_max and f > 0, largest amplitude first."""
        return tuple(m for m in self.modes if m.freq_hz > 0.0 and f_min <= m.freq_hz <= f_max)

    def dominant(self, f_min: float = 0.0, f_max: float = math.inf) -> Mode | None:
        """The oscillatory mode of largest amplitude in the band, None if there is none."""
        modes = self.oscillatory(f_min, f_max)
        return modes[0] if modes else None


def _as_channels(y: np.ndarray) -> np.ndarray:
    arr = np.asarray(y, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"expected a (time, channel) array, got shape {arr.shape}")
    return arr


def sample_period(t: np.ndarray, rtol: float = 1e-6) -> float:
    """The uniform sample period of t (ValueError if t is not uniformly sampled)."""
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or len(t) < 3:
        raise ValueError("t must be a 1-D array of at least 3 samples")
    d = np.diff(t)
    dt = float(np.median(d))
    if not (dt > 0.0 and np.all(np.abs(d - dt) <= rtol * max(dt, abs(t[-1])))):
        raise ValueError("matrix pencil needs uniformly sampled t")
    return dt


def decimate_by_mean(y: np.ndarray, q: int) -> np.ndarray:
    """Means over consecutive blocks of q samples (a trailing partial block is dropped)."""
    y = _as_channels(y)
    if q <= 1:
        return y
    n = (len(y) // q) * q
    return y[:n].reshape(n // q, q, y.shape[1]).mean(axis=1)


def _hankel_stack(y: np.ndarray, pencil: int) -> np.ndarray:
    """Vertically stacked (n - L) x (L + 1) Hankel matrices of each channel."""
    n = len(y)
    blocks = [scipy.linalg.hankel(y[: n - pencil, c], y[n - pencil - 1:, c])
              for c in range(y.shape[1])]
    return np.vstack(blocks)


def _mode_table(z: np.ndarray, residues: np.ndarray, dt: float) -> list[Mode]:
    """Poles and residues to modes; a conjugate pair becomes one mode of f > 0."""
    modes = []
    for i, zi in enumerate(z):
        s = np.log(zi) / dt
        if s.imag < -1e-9 * max(1.0, abs(s)):
            continue  # the conjugate of a pair: counted with its partner
        pair = s.imag > 1e-9 * max(1.0, abs(s))
        amp = float(np.sum(np.abs(residues[:, i]))) * (2.0 if pair else 1.0)
        mag = abs(s)
        zeta = -s.real / mag if mag > 0 else 0.0
        modes.append(Mode(freq_hz=float(s.imag / (2 * math.pi)) if pair else 0.0,
                          sigma=float(s.real), zeta=float(zeta), amplitude=amp))
    modes.sort(key=lambda m: -m.amplitude)
    return modes


def matrix_pencil(t: np.ndarray, y: np.ndarray, order: int | None = None,
                  svd_rtol: float = DEFAULT_SVD_RTOL, max_order: int = DEFAULT_MAX_ORDER,
                  rate_hz: float | None = DEFAULT_RATE_HZ, pencil_fraction: float = 0.4,
                  remove_mean: bool = False) -> ModalFit:
    """Modes common to the channels of y(t) by the multi-channel matrix pencil (module doc).

    order: number of poles to keep (None: singular values above svd_rtol times the largest,
    at most max_order). rate_hz: decimate (block means) to about this sample rate, None = no
    decimation. pencil_fraction: pencil parameter L as a fraction of the samples (Hua & Sarkar
    recommend n/3..n/2 for noise). remove_mean: subtract each channel's mean first (a constant
    offset otherwise appears as a real mode at s = 0).
    """
    dt0 = sample_period(t)
    y = _as_channels(y)
    if len(y) != len(t):
        raise ValueError(f"t has {len(t)} samples, y has {len(y)}")
    if not np.all(np.isfinite(y)):
        raise ValueError("y has non-finite values")
    if remove_mean:
        y = y - y.mean(axis=0)
    q = 1 if rate_hz is None else max(1, round(1.0 / (rate_hz * dt0)))
    yd = decimate_by_mean(y, q)
    dt = dt0 * q
    n = len(yd)
    if n < 8:
        raise ValueError(f"too few samples for a matrix pencil ({n} after decimation by {q})")
    pencil = int(min(max(2, round(pencil_fraction * n)), n - 2))
    scale = float(np.max(np.abs(yd)))
    if scale == 0.0:
        return ModalFit((), 0, dt, 0.0)
    hank = _hankel_stack(yd / scale, pencil)
    _, sv, vh = scipy.linalg.svd(hank, full_matrices=False, lapack_driver="gesvd")
    if order is None:
        order = int(np.sum(sv > svd_rtol * sv[0]))
        order = min(order, max_order)
    order = int(min(max(order, 1), pencil, len(sv)))
    v = vh[:order].T  # (L+1, M): the dominant right singular vectors
    v1, v2 = v[:-1], v[1:]
    z = scipy.linalg.eigvals(np.linalg.lstsq(v1, v2, rcond=None)[0])
    z = z[np.abs(z) > 1e-12]  # a zero pole carries no mode (log undefined)
    # Residues: y_c(k) = Σ_i R_ci z_i^k, least squares over all decimated samples.
    k = np.arange(n)
    vander = z[None, :] ** k[:, None]
    residues, *_ = np.linalg.lstsq(vander, yd.astype(complex), rcond=None)
    fit = (vander @ residues).real
    rms = float(np.sqrt(np.mean(yd ** 2)))
    err = float(np.sqrt(np.mean((yd - fit) ** 2))) / rms if rms > 0 else 0.0
    modes = _mode_table(z, residues.T, dt)
    return ModalFit(tuple(modes), order, dt, err)


def settling_time(t: np.ndarray, y: np.ndarray, band: float | None = None,
                  relative_band: float = 0.05, t_start: float | None = None,
                  hold_s: float = 1.0) -> float:
    """Time from t_start until every channel stays inside ±band (inf: not settled).

    band: absolute half-width; None = relative_band times the largest |y| after t_start.
    Returns 0 if y never leaves the band after t_start, inf if it is inside the band for less
    than hold_s at the end of the window (an oscillation passing through zero there has not
    settled).
    """
    t = np.asarray(t, dtype=float)
    y = _as_channels(y)
    t0 = float(t[0]) if t_start is None else float(t_start)
    after = t >= t0 - 1e-12
    if not np.any(after):
        raise ValueError(f"t_start {t0} beyond the last sample {t[-1]}")
    ta, ya = t[after], np.abs(y[after])
    env = ya.max(axis=1)
    width = relative_band * float(env.max()) if band is None else float(band)
    outside = np.flatnonzero(env > width)
    if len(outside) == 0:
        return 0.0
    last = outside[-1]
    if last == len(ta) - 1 or ta[-1] - ta[last + 1] < hold_s:
        return math.inf
    return float(ta[last + 1] - t0)


def envelope_decay_rate(t: np.ndarray, y: np.ndarray, window_s: float = 1.0,
                        t_start: float | None = None) -> float:
    """σ_env, 1/s: slope of ln(rms over channels and a window) against the windows' centres.

    A mode-free summary of how fast the whole response decays (negative = decaying); the rms
    over windows of window_s (about one electromechanical period) smooths the oscillation.
    NaN with fewer than 3 windows.
    """
    t = np.asarray(t, dtype=float)
    y = _as_channels(y)
    t0 = float(t[0]) if t_start is None else float(t_start)
    edges = np.arange(t0, t[-1] + 1e-9, window_s)
    centres, logs = [], []
    for lo, hi in itertools.pairwise(edges):
        sel = (t >= lo) & (t < hi)
        rms = float(np.sqrt(np.mean(y[sel] ** 2))) if np.any(sel) else 0.0
        if rms > 0.0:
            centres.append(0.5 * (lo + hi))
            logs.append(math.log(rms))
    if len(centres) < 3:
        return math.nan
    return float(np.polyfit(centres, logs, 1)[0])


def centre_of_inertia(x: np.ndarray, weights: np.ndarray,
                      online: np.ndarray | None = None) -> np.ndarray:
    """Σ_j w_j x_j / Σ_j w_j per sample (x: (n, m), weights: (m,), e.g. inertia constants);
    online (n, m) bool: only the machines in service at each sample (a unit a gen_trip took
    out is no part of the centre of inertia from then on)."""
    x = _as_channels(x)
    w = np.asarray(weights, dtype=float)
    if w.shape != (x.shape[1],) or not np.all(w > 0):
        raise ValueError(f"weights must be {x.shape[1]} positive values")
    if online is None or np.all(online):
        return x @ w / w.sum()
    wk = np.where(online, w, 0.0)
    return np.sum(np.where(online, x, 0.0) * wk, axis=1) / wk.sum(axis=1)


def coi_relative(x: np.ndarray, weights: np.ndarray,
                 online: np.ndarray | None = None) -> np.ndarray:
    """x_j - x_COI per sample: the part of x that the machines do against each other (0 for
    a machine out of service at that sample, see centre_of_inertia)."""
    x = _as_channels(x)
    rel = x - centre_of_inertia(x, weights, online)[:, None]
    return rel if online is None else np.where(online, rel, 0.0)


def max_coi_angle_deviation(delta: np.ndarray, weights: np.ndarray,
                            online: np.ndarray | None = None) -> float:
    """max over samples and machines in service of |δ_j - δ_COI| (rad)."""
    return float(np.max(np.abs(coi_relative(delta, weights, online))))


def synchronized(delta: np.ndarray, weights: np.ndarray, limit: float = math.pi) -> bool:
    """All rotor angles stay within `limit` rad of the centre of angle."""
    return max_coi_angle_deviation(delta, weights) <= limit


@dataclass(frozen=True)
class DampingSummary:
    """Damping of one run's free response (see :func:`damping_summary`)."""

    t_start: float  # window start, s (the last event)
    sigma_env: float  # envelope decay rate of the rms over 1 s windows, 1/s
    freq_hz: float  # dominant electromechanical mode (NaN: none found)
    sigma: float  # its real part, 1/s
    zeta: float  # its damping ratio
    slowest_zeta: float  # smallest damping ratio among the significant modes in the band
    slowest_freq_hz: float
    settling_s: float  # settling time to the band below (inf: not settled in the window)
    settling_band: float  # the band used, in y's unit
    max_angle_dev: float  # max |δ - δ_COI| over the whole run, rad
    synchronized: bool
    fit_error: float
    modes: tuple[Mode, ...]  # significant modes in the band, largest first

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["modes"] = [m.to_dict() for m in self.modes]
        return d


def damping_summary(t: np.ndarray, speed: np.ndarray, delta: np.ndarray,
                    weights: np.ndarray, t_start: float, band: float | None = None,
                    relative_band: float = 0.05, f_band: tuple[float, float] = (0.1, 3.0),
                    significant: float = 0.05, sync_limit: float = math.pi,
                    online: np.ndarray | None = None,
                    **pencil_options: object) -> DampingSummary:
    """Modes, settling and synchronism of a run from its machine speeds and angles.

    speed, delta: (n, m) rotor speed deviations and angles of all samples; weights: (m,)
    inertia constants; the modal fit and the settling time use the COI-relative speeds from
    t_start (the last event) on. A mode counts as significant if its amplitude is at least
    `significant` times the dominant one's; `slowest_zeta` is the least damped of those.
    online (n, m) bool: the machines in service (centre_of_inertia); a machine out of
    service anywhere in the window is left out of the fit and the settling time.
    """
    t = np.asarray(t, dtype=float)
    rel = coi_relative(speed, weights, online)
    after = t >= t_start - 1e-12
    ta, ya = t[after], rel[after]
    if online is not None:
        ya = ya[:, np.all(np.asarray(online)[after], axis=0)]
    fit = matrix_pencil(ta, ya, **pencil_options)  # type: ignore[arg-type]
    in_band = fit.oscillatory(*f_band)
    dom = in_band[0] if in_band else None
    sig = tuple(m for m in in_band if dom and m.amplitude >= significant * dom.amplitude)
    slow = min(sig, key=lambda m: m.zeta) if sig else None
    width = relative_band * float(np.max(np.abs(ya))) if band is None else float(band)
    max_dev = max_coi_angle_deviation(delta, weights, online)
    nan = math.nan
    return DampingSummary(
        t_start=float(t_start), sigma_env=envelope_decay_rate(ta, ya),
        freq_hz=dom.freq_hz if dom else nan,
        sigma=dom.sigma if dom else nan, zeta=dom.zeta if dom else nan,
        slowest_zeta=slow.zeta if slow else nan, slowest_freq_hz=slow.freq_hz if slow else nan,
        settling_s=settling_time(ta, ya, band=width), settling_band=width,
        max_angle_dev=max_dev, synchronized=max_dev <= sync_limit, fit_error=fit.fit_error,
        modes=sig)
