"""Performance metrics over logged arrays (control-spec §5), numpy, offline (not the hot path).

Conventions: ``t`` in s, increasing, uniform or not; integrals use the trapezoidal rule on the
samples as given. Every function returns ``nan`` when its window holds too few samples (empty,
or fewer than 2 for integrals and rates) instead of raising; only arrays of different lengths
raise ValueError (a caller bug, not short data). Units follow the signals: an error in m gives
IAE in m s, ISE in m^2 s, ITAE in m s^2.
"""

from __future__ import annotations

import math

import numpy as np

NAN = float("nan")


def _arr(x) -> np.ndarray:
    return np.asarray(x, dtype=float).ravel()


def _pair(t, y) -> tuple[np.ndarray, np.ndarray]:
    t = _arr(t)
    y = _arr(y)
    if t.shape != y.shape:
        raise ValueError(f"time and signal lengths differ: {t.size} vs {y.size}")
    return t, y


def window_mask(t, t_from: float | None = None, t_to: float | None = None) -> np.ndarray:
    """Boolean mask of samples with t_from <= t <= t_to (either bound optional)."""
    t = _arr(t)
    m = np.ones(t.shape, dtype=bool)
    if t_from is not None:
        m &= t >= t_from
    if t_to is not None:
        m &= t <= t_to
    return m


def _trapz(t: np.ndarray, y: np.ndarray) -> float:
    if t.size < 2:
        return NAN
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def rms(x, t=None) -> float:
    """Root mean square. With ``t``, time-weighted: sqrt(int x^2 dt / duration)."""
    x = _arr(x)
    if x.size == 0:
        return NAN
    if t is None:
        return float(np.sqrt(np.mean(x * x)))
    t, x = _pair(t, x)
    if t.size < 2 or t[-1] <= t[0]:
        return float(np.sqrt(np.mean(x * x)))
    return float(np.sqrt(_trapz(t, x * x) / (t[-1] - t[0])))


def max_abs(x) -> float:
    x = _arr(x)
    return float(np.max(np.abs(x))) if x.size else NAN


def iae(t, e) -> float:
    """Integral of |e| dt."""
    t, e = _pair(t, e)
    return _trapz(t, np.abs(e))


def ise(t, e) -> float:
    """Integral of e^2 dt."""
    t, e = _pair(t, e)
    return _trapz(t, e * e)


def itae(t, e, t0: float | None = None) -> float:
    """Integral of (t - t0)|e| dt over t >= t0 (t0 defaults to the first sample)."""
    t, e = _pair(t, e)
    if t.size == 0:
        return NAN
    if t0 is None:
        t0 = float(t[0])
    m = t >= t0
    return _trapz(t[m], (t[m] - t0) * np.abs(e[m]))


def _last_exit(tt: np.ndarray, dev: np.ndarray, band: float, t_event: float) -> float:
    """Time after ``t_event`` at which ``dev`` enters ``band`` for good (0 if never outside,
    nan if still outside at the end). The crossing is interpolated linearly between the last
    sample outside and the next one, so the result does not quantise to the sample period."""
    if tt.size == 0 or not (math.isfinite(band) and band >= 0):
        return NAN
    out = dev > band
    if not out.any():
        return 0.0
    if out[-1]:
        return NAN
    i = int(np.flatnonzero(out)[-1])
    d0, d1 = dev[i], dev[i + 1]
    frac = (d0 - band) / (d0 - d1) if d0 != d1 else 0.0
    return float(tt[i] + frac * (tt[i + 1] - tt[i]) - t_event)


def settling_time(t, y, target: float, band_abs: float, t_event: float, t_end: float | None = None) -> float:
    """Settling time (s) after ``t_event``: the last time |y - target| > band_abs (interpolated
    crossing), minus t_event; 0 if always inside; nan if outside at the end of the window.

    For the usual 2 % settling time pass band_abs = 0.02 * |step size|. ``t_end`` ends the
    window (e.g. before the next reference change).
    """
    t, y = _pair(t, y)
    if not (math.isfinite(target) and math.isfinite(t_event)):
        return NAN
    m = window_mask(t, t_event, t_end)
    return _last_exit(t[m], np.abs(y[m] - target), band_abs, t_event)


def overshoot_pct(t, y, y_start: float, y_final: float, t_event: float, t_end: float | None = None) -> float:
    """Overshoot (%, >= 0) after ``t_event``: the largest excursion of y beyond y_final in the
    step's direction, relative to |y_final - y_start|. nan for a zero step or an empty window."""
    t, y = _pair(t, y)
    step = y_final - y_start
    if not (math.isfinite(step) and step != 0 and math.isfinite(t_event)):
        return NAN
    m = window_mask(t, t_event, t_end)
    if not m.any():
        return NAN
    peak = float(np.max((y[m] - y_final) * math.copysign(1.0, step)))
    return max(0.0, peak) / abs(step) * 100.0


def steady_state_error(t, e, window_s: float) -> float:
    """Mean of e over the last ``window_s`` seconds of the data (signed, units of e)."""
    t, e = _pair(t, e)
    if t.size == 0:
        return NAN
    m = t >= t[-1] - window_s
    return float(np.mean(e[m]))


def sag_and_recovery(t, e, t_event: float, band_abs: float = 0.01, t_end: float | None = None) -> tuple[float, float]:
    """Disturbance response after ``t_event`` (e.g. a payload attach).

    Returns (sag, recovery_s): sag = max |e| after the event (units of e); recovery_s = time from
    the event until |e| <= band_abs for good (interpolated), 0 if it never left the band, nan if
    it is not back inside by the end. (nan, nan) for an empty window.
    """
    t, e = _pair(t, e)
    m = window_mask(t, t_event, t_end)
    if not m.any():
        return NAN, NAN
    dev = np.abs(e[m])
    return float(np.max(dev)), _last_exit(t[m], dev, band_abs, t_event)


def total_variation_per_s(t, u) -> float:
    """Total variation per second: sum |u[k+1] - u[k]| / duration (units of u per s).
    A sine of amplitude A at f Hz gives 4 A f."""
    t, u = _pair(t, u)
    if t.size < 2 or not t[-1] > t[0]:
        return NAN
    return float(np.sum(np.abs(np.diff(u))) / (t[-1] - t[0]))


def _spectrum(t, u) -> tuple[np.ndarray, np.ndarray] | None:
    """One-sided power spectrum (f in Hz, P in units of u^2) of the linearly detrended, Hann
    windowed signal, scaled so that sum(P) estimates the mean square of the detrended signal.
    A non-uniform log is first resampled (linear interpolation) at its median sample period."""
    t, u = _pair(t, u)
    if t.size < 8:
        return None
    dt = np.diff(t)
    dt_med = float(np.median(dt))
    if not (dt_med > 0 and np.all(dt > 0)):
        return None
    if np.max(np.abs(dt - dt_med)) > 1e-3 * dt_med:
        tu = t[0] + dt_med * np.arange(int((t[-1] - t[0]) / dt_med) + 1)
        u = np.interp(tu, t, u)
        t = tu
    n = u.size
    if n < 8:
        return None
    x = t - t.mean()
    sxx = float(np.dot(x, x))
    slope = float(np.dot(x, u - u.mean())) / sxx if sxx > 0 else 0.0
    r = u - u.mean() - slope * x
    w = np.hanning(n)
    X = np.fft.rfft(r * w)
    p = (X.real ** 2 + X.imag ** 2) / (n * float(np.dot(w, w)))
    if n % 2 == 0:
        p[1:-1] *= 2.0
    else:
        p[1:] *= 2.0
    return np.fft.rfftfreq(n, dt_med), p


def power_above_hz(t, u, f_hz: float = 5.0) -> tuple[float, float]:
    """Spectral power of u strictly above ``f_hz`` (Hz), via np.fft of the linearly detrended,
    Hann-windowed signal. Returns (fraction of the detrended signal's total power, absolute power
    as a mean square in units of u^2). A constant signal gives (0.0, 0.0); too short (< 8 samples)
    gives (nan, nan). A 10 Hz sine gives fraction ~1, a 1 Hz one ~0 (f_hz = 5)."""
    spec = _spectrum(t, u)
    if spec is None:
        return NAN, NAN
    f, p = spec
    total = float(np.sum(p))
    above = float(np.sum(p[f > f_hz]))
    if total <= 0.0:
        return 0.0, 0.0
    return above / total, above


def chattering_frequency_hz(t, u, f_min_hz: float = 2.0) -> float:
    """Dominant frequency (Hz) of u above ``f_min_hz``: the spectral peak, refined by parabolic
    interpolation of log power over the neighbouring bins. nan if there is no power there."""
    spec = _spectrum(t, u)
    if spec is None:
        return NAN
    f, p = spec
    idx = np.flatnonzero(f > f_min_hz)
    if idx.size == 0 or not np.max(p[idx]) > 0:
        return NAN
    k = int(idx[np.argmax(p[idx])])
    fk = float(f[k])
    if 0 < k < p.size - 1 and p[k - 1] > 0 and p[k + 1] > 0:
        a, b, c = np.log(p[k - 1]), np.log(p[k]), np.log(p[k + 1])
        den = a - 2.0 * b + c
        if den < 0:
            fk += 0.5 * (a - c) / den * float(f[1] - f[0])
    return fk


def saturation_duty(flags) -> float:
    """Fraction (0..1) of samples with a nonzero saturation flag."""
    x = _arr(flags)
    return float(np.mean(x != 0)) if x.size else NAN


def first_entry_time(t, s, eps: float, t0: float = 0.0) -> float:
    """Reaching time (s): first time at or after t0 with |s| <= eps, minus t0; nan if never."""
    t, s = _pair(t, s)
    m = t >= t0
    idx = np.flatnonzero(np.abs(s[m]) <= eps)
    if idx.size == 0:
        return NAN
    return float(t[m][idx[0]] - t0)


def effort_l2(t, u) -> float:
    """Control effort about the mean: int (u - mean(u))^2 dt, mean time-weighted (units u^2 s)."""
    t, u = _pair(t, u)
    if t.size < 2 or not t[-1] > t[0]:
        return NAN
    mean = _trapz(t, u) / (t[-1] - t[0])
    d = u - mean
    return _trapz(t, d * d)


def dominant_oscillation(t, u, f_min_hz: float, f_max_hz: float = math.inf) -> tuple[float, float]:
    """The strongest sustained oscillation of u between ``f_min_hz`` and ``f_max_hz`` (Hz).

    Returns (frequency in Hz, amplitude in units of u): the Hann-windowed spectral peak, its
    amplitude estimated from the power of the peak bin and its two neighbours (a sine of
    amplitude A gives ~A whatever its phase). A transient (a step, a decaying overshoot) spreads
    its power over many bins and reads far smaller than its size: that is the point, a limit
    cycle keeps its power in one line. (nan, nan) when the log is too short or has no bins there.
    """
    spec = _spectrum(t, u)
    if spec is None:
        return NAN, NAN
    f, p = spec
    idx = np.flatnonzero((f >= f_min_hz) & (f <= f_max_hz))
    if idx.size == 0:
        return NAN, NAN
    k = int(idx[np.argmax(p[idx])])
    lo, hi = max(k - 1, 1), min(k + 2, p.size)
    # the Hann window spreads a line over ~3 bins; sum(P) over them is the sine's mean square A^2/2
    # (times the window's energy share 1/1.5 of its 3 central bins ~ 0.94: close enough for a flag)
    mean_square = float(np.sum(p[lo:hi]))
    return float(f[k]), math.sqrt(2.0 * mean_square)
