"""Movement onsets and the alignment of a motion signal with a display signal: the one analysis
behind ``vr-latency measure-rig`` and ``vr-latency measure-video``.

Both commands hand in two signals sampled at the same instants (int ns): ``motion``, the quantity
the head (or the moving marker) describes (degrees integrated from a gyro, a marker's position in
pixels), and ``display``, what the display shows of it (a photodiode's count, a region's
brightness, a displayed marker's position), in any affine unit of the same quantity. Like with
like:

1. the **lag** that best aligns the two over the whole recording: the peak of the
   cross-correlation of their rates of change (both resampled to one uniform grid), refined
   between grid steps by a parabola (:func:`xcorr_lag_ns`);
2. the display is **calibrated** into the motion's unit by least squares at that lag
   (``display ≈ gain * motion(t - lag) + offset``, :func:`calibrate`);
3. each **movement onset** (a still stretch, then motion) is found on both signals with the same
   threshold in the same unit: the instant each first departs by ``threshold`` from its own
   level at rest just before the movement, interpolated between samples (:func:`onsets`).

A threshold on the rate of change of one signal against a threshold on the level of the other
is not like with like: it is biased by the time the movement takes to cover the level's
threshold (the tests keep it as their negative control).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from latency.errors import LatencyError

__all__ = [
    "DEFAULT_MAX_LAG_NS",
    "DEFAULT_THRESHOLD_FRACTION",
    "Alignment",
    "align",
    "calibrate",
    "onsets",
    "refine_lag_ns",
    "stats_ms",
    "uniform_grid",
    "xcorr_lag_ns",
]

DEFAULT_MAX_LAG_NS = 500_000_000
"""Longest latency searched for (ns): half a second, beyond any headset."""
DEFAULT_THRESHOLD_FRACTION = 0.1
"""Default onset threshold: this fraction of the median movement's amplitude."""
STILL_FRACTION = 0.05
"""A sample is still when the motion's smoothed speed is under this fraction of its 99th percentile."""
STILL_MIN_NS = 100_000_000
"""A movement counts only after the motion has been still this long (ns)."""
REST_WINDOW_NS = 50_000_000
"""Each signal's level at rest: its median over this long before the motion's still stretch ends."""
XCORR_STEP_NS = 2_000_000
"""The cross-correlation runs on rates of change over this long (or the sample interval, if
longer): an hour at 1 kHz correlates in half the time, and the refinement places the lag."""
REFINE_SPAN_NS = 6_000_000
"""The least-squares refinement of the lag searches this far either side of the correlation's peak (ns)."""
CROSSING_SPAN_NS = 20_000_000
"""A signal's crossing of the threshold is the midpoint of its first crossing and its last
upward crossing within this long after (ns): see :func:`_crossing`."""
SMOOTH_NS = 10_000_000
"""Length of the moving average the speed (for stillness only) is smoothed over (ns)."""


@dataclass(frozen=True)
class Alignment:
    """What :func:`align` found. Times int ns on the recording's clock; levels in the motion's
    unit (``display_cal`` is the display calibrated into it)."""

    t_ns: np.ndarray
    motion: np.ndarray
    display: np.ndarray
    display_cal: np.ndarray
    gain: float
    offset: float
    xcorr_lag_ns: float
    threshold: float
    motion_onsets_ns: np.ndarray
    display_onsets_ns: np.ndarray

    @property
    def latencies_ns(self) -> np.ndarray:
        """Per movement: display onset - motion onset (ns, float)."""
        return self.display_onsets_ns - self.motion_onsets_ns

    @property
    def events(self) -> int:
        return int(self.motion_onsets_ns.size)


def stats_ms(x_ns: np.ndarray, digits: int = 3) -> dict[str, float | None]:
    """``{p50, mean, std, min, max}`` in ms of the finite values of ``x_ns`` (numpy's median and
    population std), rounded to ``digits`` decimals (3: µs); None each when there are none. The
    one summary of measured latencies: ``measure-rig``, ``measure-video`` and ``movement``
    (which rounds to 4)."""
    x = np.asarray(x_ns, dtype=np.float64)
    x = x[np.isfinite(x)] / 1e6
    if x.size == 0:
        return {k: None for k in ("p50", "mean", "std", "min", "max")}
    return {"p50": round(float(np.median(x)), digits), "mean": round(float(x.mean()), digits),
            "std": round(float(x.std()), digits), "min": round(float(x.min()), digits), "max": round(float(x.max()), digits)}


def uniform_grid(t_ns: np.ndarray) -> tuple[np.ndarray, int]:
    """(uniform times from the first sample to the last at the median sample interval, that
    interval) in ns; the interval is at least 1 ns."""
    step = max(1, int(np.median(np.diff(t_ns)))) if t_ns.size > 1 else 1
    n = int((t_ns[-1] - t_ns[0]) // step) + 1
    return t_ns[0] + step * np.arange(n, dtype=np.int64), step


def _parabola(y_m: float, y_0: float, y_p: float) -> float:
    """Offset of a parabola's vertex through (-1, y_m), (0, y_0), (1, y_p), in steps (|.| <= 0.5)."""
    den = y_m - 2 * y_0 + y_p
    return 0.0 if den == 0 else float(np.clip(0.5 * (y_m - y_p) / den, -0.5, 0.5))


def xcorr_lag_ns(t_ns: np.ndarray, motion: np.ndarray, display: np.ndarray,
                 max_lag_ns: int = DEFAULT_MAX_LAG_NS) -> tuple[float, int]:
    """(lag, sign): the delay of ``display`` behind ``motion`` (ns, float, in [-max_lag, max_lag])
    that maximises the magnitude of the cross-correlation of their rates of change, and the sign
    of the correlation there (-1: the display falls when the motion rises)."""
    grid, step = uniform_grid(t_ns)
    if grid.size < 8:
        raise LatencyError("recording", f"too short to align: {grid.size} samples")
    q = max(1, min(XCORR_STEP_NS // step, grid.size // 8))     # rates over XCORR_STEP_NS: the peak is
    grid, step = grid[::q], step * q                             # placed finely by refine_lag_ns
    m = np.diff(np.interp(grid, t_ns, motion))
    d = np.diff(np.interp(grid, t_ns, display))
    m -= m.mean()
    d -= d.mean()
    n = m.size
    k = min(int(max_lag_ns // step), n - 1)
    size = 1 << int(n + k).bit_length()     # zero padding by the largest lag: no lag searched wraps
    xc = np.fft.irfft(np.fft.rfft(d, size) * np.conj(np.fft.rfft(m, size)), size)
    lags = np.concatenate([np.arange(-k, 0), np.arange(0, k + 1)])
    values = np.concatenate([xc[size - k:], xc[: k + 1]])
    i = int(np.argmax(np.abs(values)))
    if values[i] == 0:
        raise LatencyError("recording", "the display never changes with the motion (no correlation at any lag)")
    frac = 0.0
    if 0 < i < values.size - 1:
        frac = _parabola(abs(values[i - 1]), abs(values[i]), abs(values[i + 1]))
    return float((lags[i] + frac) * step), int(np.sign(values[i]))


def calibrate(t_ns: np.ndarray, motion: np.ndarray, display: np.ndarray, lag_ns: float) -> tuple[float, float]:
    """(gain, offset) of the least-squares fit ``display(t) ≈ gain * motion(t - lag) + offset``
    over the samples whose ``t - lag`` lies within the recording."""
    shifted = t_ns - lag_ns
    keep = (shifted >= t_ns[0]) & (shifted <= t_ns[-1])
    if keep.sum() < 2:
        raise LatencyError("recording", "shorter than the lag between motion and display")
    x = np.interp(shifted[keep], t_ns, motion)
    y = display[keep]
    xm, ym = float(x.mean()), float(y.mean())
    x -= xm
    sxx = float(np.dot(x, x))
    gain = float(np.dot(x, y - ym)) / sxx if sxx > 0 else 0.0
    offset = ym - gain * xm
    if not np.isfinite(gain) or gain == 0:
        raise LatencyError("recording", "the display does not follow the motion (calibration gain 0)")
    return float(gain), float(offset)


class _Residuals:
    """Mean squared residual of the least-squares fit ``d[i] ≈ g m[i - k] + c`` on one uniform
    grid, for any lag k: the sums over each overlap from prefix sums, the cross term one dot
    product (both signals centred first, so the sums keep their precision)."""

    def __init__(self, m: np.ndarray, d: np.ndarray) -> None:
        self.m, self.d = m - m.mean(), d - d.mean()
        z = np.zeros(1)
        self.cm, self.cd = np.concatenate([z, np.cumsum(self.m)]), np.concatenate([z, np.cumsum(self.d)])
        self.cmm = np.concatenate([z, np.cumsum(self.m * self.m)])
        self.cdd = np.concatenate([z, np.cumsum(self.d * self.d)])

    def __call__(self, k: int) -> float:
        n = self.m.size
        (a, b), (c, e) = ((0, n - k), (k, n)) if k >= 0 else ((-k, n), (0, n + k))   # x = m[a:b], y = d[c:e]
        size = b - a
        sx, sy = self.cm[b] - self.cm[a], self.cd[e] - self.cd[c]
        sxx = self.cmm[b] - self.cmm[a] - sx * sx / size
        syy = self.cdd[e] - self.cdd[c] - sy * sy / size
        sxy = float(np.dot(self.m[a:b], self.d[c:e])) - sx * sy / size
        return float((syy - (sxy * sxy / sxx if sxx > 0 else 0.0)) / size)


def refine_lag_ns(t_ns: np.ndarray, motion: np.ndarray, display: np.ndarray, coarse_ns: float,
                  span_ns: int = REFINE_SPAN_NS) -> float:
    """The lag within ``span_ns`` of ``coarse_ns`` at which the calibrated display best matches
    the delayed motion (least squares), both resampled once onto a uniform grid: whole grid steps,
    then a parabola through the best three. The cross-correlation of rates finds the right peak;
    the levels place it to a fraction of a sample (noise in rates of change blurs the peak by
    milliseconds)."""
    grid, step = uniform_grid(t_ns)
    m = np.interp(grid, t_ns, motion)
    d = np.interp(grid, t_ns, display)
    k0 = int(round(coarse_ns / step))
    span = max(2, int(span_ns // step))
    ks = [k for k in range(k0 - span, k0 + span + 1) if abs(k) < grid.size // 2]
    if len(ks) < 3:
        return float(coarse_ns)
    residual = _Residuals(m, d)
    res = np.array([residual(k) for k in ks])
    i = int(np.argmin(res))
    frac = _parabola(res[i - 1], res[i], res[i + 1]) if 0 < i < res.size - 1 else 0.0
    return float((ks[i] + frac) * step)


def _interp_at(t_ns: np.ndarray, x: np.ndarray, j: int, level: float) -> float:
    """The instant between samples j-1 and j at which ``x`` passes ``level`` (linear)."""
    if j == 0:
        return float(t_ns[0])
    y0, y1 = float(x[j - 1]) - level, float(x[j]) - level
    f = 0.0 if y1 == y0 else min(1.0, max(0.0, -y0 / (y1 - y0)))
    t0 = int(t_ns[j - 1])
    return float(t0 + f * (int(t_ns[j]) - t0))


def _crossing(t_ns: np.ndarray, x: np.ndarray, start: int, stop: int, level: float, sign: int) -> float | None:
    """When ``sign * (x - level)`` reaches 0 in samples [start, stop): the midpoint of its first
    crossing and its last upward crossing within CROSSING_SPAN_NS after that (noise makes a
    signal cross back and forth; the first crossing alone comes early, the last alone late; a
    clean signal, a display's steps included, crosses once and both are the same), each
    interpolated linearly between samples; None if it never does."""
    y = sign * (x[start:stop] - level)
    hit = np.flatnonzero(y >= 0)
    if hit.size == 0:
        return None
    i = int(hit[0])
    first = _interp_at(t_ns, x, start + i, level) if i > 0 else float(t_ns[start])
    end = int(np.searchsorted(t_ns, t_ns[start + i] + CROSSING_SPAN_NS, side="right")) - start
    ups = np.flatnonzero((y[i:end - 1] < 0) & (y[i + 1:end] >= 0))
    if ups.size == 0:
        return first
    j = start + i + 1 + int(ups[-1])
    return 0.5 * (first + _interp_at(t_ns, x, j, level))


def _still(t_ns: np.ndarray, motion: np.ndarray) -> np.ndarray:
    """Boolean per sample: the motion's speed over SMOOTH_NS (the change of its moving average
    across that span, so that noise averages out) is small."""
    step = max(1.0, float(np.median(np.diff(t_ns))))
    w = max(1, int(round(SMOOTH_NS / step)))
    smooth = _moving_average(motion, w)
    h = max(1, w // 2)
    i = np.arange(t_ns.size)
    a, b = np.clip(i - h, 0, t_ns.size - 1), np.clip(i + h, 0, t_ns.size - 1)
    dt = np.maximum(1, t_ns[b] - t_ns[a]).astype(np.float64)
    speed = np.abs(smooth[b] - smooth[a]) / dt
    speed[:h] = speed[h]                       # the moving average's edges are not motion
    speed[-h:] = speed[-h - 1]
    peak = float(np.percentile(speed, 99))
    still = speed <= STILL_FRACTION * peak
    # runs shorter than the smoothing (noise flickering across the line) take their neighbours' state
    return _close_runs(_close_runs(still, w, True), w, False)


def _moving_average(x: np.ndarray, w: int) -> np.ndarray:
    """``np.convolve(x, ones(w) / w, mode="same")`` (zeros beyond the ends) from prefix sums."""
    if w <= 1:
        return x
    if w > x.size:
        return np.convolve(x, np.ones(w) / w, mode="same")
    c = np.concatenate([np.zeros(1), np.cumsum(x)])
    end = np.arange(x.size) + (w - 1) // 2 + 1          # x[end - w:end] is the window of each output
    return (c[np.minimum(end, x.size)] - c[np.maximum(end - w, 0)]) / w


def _close_runs(mask: np.ndarray, shortest: int, value: bool) -> np.ndarray:
    """``mask`` with every run of ``not value`` shorter than ``shortest`` samples, between runs of
    ``value``, set to ``value``."""
    m = mask.copy()
    change = np.flatnonzero(np.diff(m.astype(np.int8))) + 1
    bounds = np.concatenate([[0], change, [m.size]])
    for a, b in zip(bounds[:-1], bounds[1:]):
        if m[a] != value and b - a < shortest and a > 0 and b < m.size:
            m[a:b] = value
    return m


def _medians(x: np.ndarray, windows: list[slice]) -> np.ndarray:
    """The median of ``x`` over each window (slices of equal lengths are taken together)."""
    out = np.empty(len(windows))
    size = np.array([w.stop - w.start for w in windows])
    for n in np.unique(size):
        k = np.flatnonzero(size == n)
        if n == 0:
            out[k] = np.nan
            continue
        start = np.array([windows[i].start for i in k])
        out[k] = np.median(x[start[:, None] + np.arange(n)[None, :]], axis=1)
    return out


def _segment_extremes(x: np.ndarray, start: np.ndarray, stop: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(max, min) of ``x[start:stop]`` per segment (``stop`` at most ``x.size``; NaN for an empty one)."""
    hi, lo = np.full(start.size, np.nan), np.full(start.size, np.nan)
    ok = stop > start
    if ok.any():
        bounds = np.stack([start[ok], stop[ok]], axis=1).ravel()
        ext = np.concatenate([x, x[-1:]])               # reduceat's bounds must lie inside the array
        hi[ok] = np.maximum.reduceat(ext, bounds)[::2]
        lo[ok] = np.minimum.reduceat(ext, bounds)[::2]
    return hi, lo


def onsets(t_ns: np.ndarray, motion: np.ndarray, display_cal: np.ndarray, threshold: float | None = None,
           max_lag_ns: int = DEFAULT_MAX_LAG_NS) -> tuple[np.ndarray, np.ndarray, float]:
    """(motion onsets, display onsets, threshold used), times in ns (float).

    A movement starts where a still stretch of at least STILL_MIN_NS ends. Each signal's rest
    level is its median over the REST_WINDOW_NS before that; its onset is the first instant it is
    ``threshold`` (the motion's unit) away from it in the movement's direction (the display's
    within ``max_lag_ns`` of the motion's and before the next movement). ``threshold`` defaults
    to DEFAULT_THRESHOLD_FRACTION of the median movement amplitude (the motion's largest
    departure from rest before the next still stretch)."""
    still = _still(t_ns, motion)
    edges = np.flatnonzero(still[:-1] & ~still[1:]) + 1          # first moving sample of each movement
    starts = np.flatnonzero(~still[:-1] & still[1:]) + 1         # first still sample of each still stretch
    starts = np.concatenate([[0] if still[0] else [], starts]).astype(np.int64)
    moves = []
    for e in edges:
        b = int(np.searchsorted(starts, e))                       # starts[b - 1] < e <= starts[b]
        if b == 0 or t_ns[e] - t_ns[starts[b - 1]] < STILL_MIN_NS:
            continue
        rest = slice(int(np.searchsorted(t_ns, t_ns[e] - REST_WINDOW_NS)), int(e))
        stop = int(starts[b]) if b < starts.size else t_ns.size
        moves.append((int(e), rest, stop))
    if not moves:
        return np.zeros(0), np.zeros(0), float(threshold or 0.0)
    rests = [r for _, r, _ in moves]
    m0s, d0s = _medians(motion, rests), _medians(display_cal, rests)
    e_at = np.array([e for e, _, _ in moves])
    stops = np.array([stop for _, _, stop in moves])
    hi, lo = _segment_extremes(motion, e_at, stops)
    up, down = hi - m0s, m0s - lo                     # the largest departure from rest either way
    amps = np.maximum(up, down)
    if threshold is None:
        threshold = DEFAULT_THRESHOLD_FRACTION * float(np.median(amps))
    m_on, d_on = [], []
    for k, (e, rest, stop) in enumerate(moves):
        m0, d0 = float(m0s[k]), float(d0s[k])
        if stop <= e or amps[k] < threshold:
            continue
        sign = 1 if up[k] >= down[k] else -1
        tm = _crossing(t_ns, motion, max(e - 1, 0), stop, m0 + sign * threshold, sign)
        if tm is None:
            continue
        horizon = int(tm) + int(max_lag_ns)
        if k + 1 < len(moves):
            horizon = min(horizon, int(t_ns[moves[k + 1][0]]))
        last = int(np.searchsorted(t_ns, horizon, side="right"))
        first = int(np.searchsorted(t_ns, t_ns[e] - REST_WINDOW_NS))
        td = _crossing(t_ns, display_cal, first, last, d0 + sign * threshold, sign)
        if td is None:
            continue
        m_on.append(tm)
        d_on.append(td)
    return np.asarray(m_on), np.asarray(d_on), float(threshold)


def align(t_ns: np.ndarray, motion: np.ndarray, display: np.ndarray, threshold: float | None = None,
          max_lag_ns: int = DEFAULT_MAX_LAG_NS) -> Alignment:
    """Cross-correlation lag, calibration and onsets of ``display`` against ``motion`` (sampled
    at the same increasing ``t_ns``). Raises LatencyError naming the recording when there is
    nothing to align (too short, no motion, a display that does not follow)."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    motion = np.asarray(motion, dtype=np.float64)
    display = np.asarray(display, dtype=np.float64)
    if t_ns.size < 8:
        raise LatencyError("recording", f"too short: {t_ns.size} samples")
    if np.any(np.diff(t_ns) <= 0):
        raise LatencyError("recording", "sample times must increase")
    if np.ptp(motion) == 0:
        raise LatencyError("recording", "no movement: the motion signal never changes")
    if np.ptp(display) == 0:
        raise LatencyError("recording", "the display signal never changes")
    coarse, _sign = xcorr_lag_ns(t_ns, motion, display, max_lag_ns)
    lag = refine_lag_ns(t_ns, motion, display, coarse)
    gain, offset = calibrate(t_ns, motion, display, lag)
    cal = (display - offset) / gain
    m_on, d_on, thr = onsets(t_ns, motion, cal, threshold, max_lag_ns)
    if m_on.size == 0:
        raise LatencyError("recording", "no movement onset found (the head must be still, then turn)")
    return Alignment(t_ns, motion, display, cal, gain, offset, lag, thr, m_on, d_on)
