"""What a measurement from outside the system would read: the model's figure to print beside a
measured one.

A measurement (a camera counting frames, a photodiode rig, a latency tester) sees a motion start
at some instant t0 and the display change at one scanline. m2p's *view latency* counts from the
instant the sensor measured the sample that set the line's view; a motion that starts at a random
instant first waits for the next sample the pipeline uses (one per frame for a pipeline that reads
the head once a frame), which the outside observer sees and view latency does not count. So, at
one line, for a motion starting at t0:

    measured(t0) = photon time of the first refresh whose view sample was measured at or after
                   t0, minus t0

Over a run, with ``R_n`` the newest view-sample instant of refreshes up to n (a running maximum,
so a repeated or re-warped frame adds nothing) and ``p_n`` refresh n's photon time at the line,
an onset in ``(R_{n-1}, R_n]`` is first shown by refresh n: measured latency is uniform on
``[p_n - R_n, p_n - R_{n-1})``. Onsets uniform over the run give a mixture of those uniforms,
weighted by their widths: its mean, standard deviation, min, max and median are exact
(:func:`distribution`).

At a line whose photon times are regular (``p_n = n P + C``, a fixed refresh), the mean is the
mean view latency plus half a refresh whatever the sampling's pattern (repeats, jitter, polling:
the sample offsets telescope out of the weighted sum); the spread is the pipeline's own (one
refresh wide, ``P / sqrt(12)``, for a pipeline that reads the head once a refresh).

A camera at F frames per second records both the motion and the display on the same frames, at
a phase of its own: a latency L is read as ``floor(L / T)`` or ``floor(L / T) + 1`` frames of
``T = 1 / F`` (the second with probability ``frac(L / T)``), so the reading is unbiased (same
mean) and takes values on whole camera frames; its spread grows by ``T^2 frac (1 - frac)`` in
variance. Exposure: a step in light (the marker starting to move, the display changing) is taken
to be seen in the first frame that has more than half its exposure after the step, on both
signals alike, so the exposure's length shifts both events equally and cancels in the difference
(motion blur and rolling shutter are not modelled; a rolling shutter adds a constant, the time
between the two regions' rows).

Scan positions are named ``first``, ``middle`` and ``last`` along the scan: the first, middle
and last of the config's sampled lines in scan order (the lines ``vr-latency budget`` reports).

Public API (stable; other commands print it beside their figures)::

    measured_latency(pipeline, line="middle", camera_fps=None, *, headset=None, sets=(),
                     frames=None, seed=None) -> MeasuredLatency
    distribution(measured_ns, photon_ns, camera_fps=None) -> dict  # {p50, mean, std, min, max} ms
    LINES = ("first", "middle", "last")

Times inside are int ns of the model's clock; figures out are ms.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from latency.config import PipelineConfig, load_pipeline
from latency.errors import LatencyError
from latency.pipeline import Model
from latency.shown import Showing, scan_positions

__all__ = ["LINES", "MeasuredLatency", "measured_latency", "distribution", "line_position", "MIN_CAMERA_FPS",
           "MAX_CAMERA_FPS"]

LINES = ("first", "middle", "last")
"""Scan positions a measurement can be modelled at, along the scan."""

MIN_CAMERA_FPS = 1.0
MAX_CAMERA_FPS = 100_000.0
"""Camera frame rates accepted (Hz): a phone's 30 to a high-speed camera's tens of thousands."""


@dataclass(frozen=True)
class MeasuredLatency:
    """What a measurement from outside would read at one line of one pipeline (ms).

    ``measured_latency_ms``: {p50, mean, std, min, max} over motions starting at random times
    (with ``camera_fps``: as that camera's frames would read it). ``view_latency_ms``: the
    model's mean view latency at the same line, for reference; ``wait_ms``: the mean wait from
    the motion's onset to the sample that sees it (measured mean = view + wait, up to repeated
    frames); ``camera_frame_ms``: one camera frame (None without a camera); ``scan_position``:
    the line's position along the scan (0 = first scanned); ``refreshes``: refreshes modelled."""

    pipeline: str
    headset: str | None
    line: str
    scan_position: int
    camera_fps: float | None
    camera_frame_ms: float | None
    measured_latency_ms: dict[str, float]
    view_latency_ms: float
    wait_ms: float
    refreshes: int

    def camera_json(self) -> dict[str, Any]:
        """``vr-latency budget --camera-fps``'s ``camera`` object: {fps, line, measured_latency_ms}
        (plus the reference figures: view_latency_ms, wait_ms, camera_frame_ms)."""
        return {"fps": self.camera_fps, "line": self.line, "measured_latency_ms": dict(self.measured_latency_ms),
                "camera_frame_ms": self.camera_frame_ms, "view_latency_ms": self.view_latency_ms,
                "wait_ms": self.wait_ms}

    def to_json(self) -> dict[str, Any]:
        """Every field, JSON-ready."""
        return {"pipeline": self.pipeline, "headset": self.headset, "line": self.line,
                "scan_position": self.scan_position, "camera_fps": self.camera_fps,
                "camera_frame_ms": self.camera_frame_ms, "measured_latency_ms": dict(self.measured_latency_ms),
                "view_latency_ms": self.view_latency_ms, "wait_ms": self.wait_ms, "refreshes": self.refreshes}


def check_line(line: str, where: str = "--camera-line") -> str:
    if line not in LINES:
        raise LatencyError(where, f"unknown scan position {line!r}; choose one of {', '.join(LINES)} (along the scan)")
    return line


def check_fps(fps: float | None, where: str = "--camera-fps") -> float | None:
    if fps is None:
        return None
    f = float(fps)
    if not (math.isfinite(f) and MIN_CAMERA_FPS <= f <= MAX_CAMERA_FPS):
        raise LatencyError(where, f"must be a camera frame rate from {MIN_CAMERA_FPS:g} to {MAX_CAMERA_FPS:g} Hz, got {fps!r}")
    return f


def line_position(cfg: PipelineConfig, line: str) -> int:
    """Scan position (0 = first scanned) of the ``first``/``middle``/``last`` sampled line, the
    lines ``vr-latency budget`` reports (its middle is the middle sampled line)."""
    check_line(line, "line")
    pos = scan_positions(cfg)
    return int({"first": pos.min(), "middle": pos[pos.size // 2], "last": pos.max()}[line])


def _segments(measured_ns: np.ndarray, photon_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) ns of each onset interval's measured latency (uniform on [lo, hi), weight hi - lo),
    only the intervals of non-zero width."""
    m = np.asarray(measured_ns, dtype=np.int64).ravel()
    p = np.asarray(photon_ns, dtype=np.int64).ravel()
    if m.shape != p.shape:
        raise ValueError(f"measured and photon arrays differ in shape: {m.shape} vs {p.shape}")
    if m.size < 2:
        raise LatencyError("measurement model", f"needs at least two refreshes, got {m.size}")
    r = np.maximum.accumulate(m)
    if np.any(p < r):
        raise ValueError("a photon time precedes the sample that set it")
    grow = np.flatnonzero(r[1:] > r[:-1]) + 1
    if grow.size == 0:
        raise LatencyError("measurement model", "the pipeline never took a new sample in the run: nothing to measure")
    lo = (p[grow] - r[grow]).astype(np.float64)
    hi = (p[grow] - r[grow - 1]).astype(np.float64)
    return lo, hi


def _tri_cdf(u: np.ndarray) -> np.ndarray:
    """CDF of the triangular density 1 - |u| on [-1, 1]."""
    u = np.clip(u, -1.0, 1.0)
    return np.where(u < 0, 0.5 * (u + 1) ** 2, 1 - 0.5 * (1 - u) ** 2)


def _round(x: float) -> float:
    return round(float(x) / 1e6, 4)


def distribution(measured_ns: np.ndarray, photon_ns: np.ndarray, camera_fps: float | None = None) -> dict[str, float]:
    """{p50, mean, std, min, max} (ms, 0.1 us) of what a measurement would read at one line,
    given each refresh's view-sample instant ``measured_ns`` (N,) and photon time ``photon_ns``
    (N,) at that line, for a motion starting at a uniformly random instant of the run: exact
    (see the module docstring). ``camera_fps``: read through a camera's frames (values on whole
    frames; p50 is then the smallest reading with at least half the probability at or below it).
    ``std`` is the distribution's (population) standard deviation."""
    lo, hi = _segments(measured_ns, photon_ns)
    w = hi - lo
    total = w.sum()
    mid = 0.5 * (lo + hi)
    mean = float((w * mid).sum() / total)
    if camera_fps is None:
        var = float((w * (w * w / 12.0 + (mid - mean) ** 2)).sum() / total)

        def cdf(x: float) -> float:
            return float(np.clip(x - lo, 0.0, w).sum() / total)

        a, b = float(lo.min()), float(hi.max())
        for _ in range(64):                 # bisection to well under a nanosecond
            c = 0.5 * (a + b)
            if cdf(c) < 0.5:
                a = c
            else:
                b = c
            if b - a < 1e-3:
                break
        return {"p50": _round(0.5 * (a + b)), "mean": _round(mean), "std": _round(math.sqrt(max(var, 0.0))),
                "min": _round(lo.min()), "max": _round(hi.max())}
    t = 1e9 / float(camera_fps)
    k = np.arange(math.floor(lo.min() / t), math.ceil(hi.max() / t) + 1, dtype=np.float64)
    # P(reading = k frames | L uniform on [lo, hi)) = mean of the hat 1 - |L / T - k| over it
    mass = (_tri_cdf(hi[:, None] / t - k[None, :]) - _tri_cdf(lo[:, None] / t - k[None, :])) * t
    pk = mass.sum(axis=0) / total
    pk /= pk.sum()
    values = k * t
    cmean = float((pk * values).sum())
    cvar = float((pk * (values - cmean) ** 2).sum())
    hit = np.flatnonzero(pk > 1e-12)
    p50 = values[int(np.searchsorted(np.cumsum(pk), 0.5 - 1e-12))]
    return {"p50": _round(p50), "mean": _round(cmean), "std": _round(math.sqrt(max(cvar, 0.0))),
            "min": _round(values[hit[0]]), "max": _round(values[hit[-1]])}


def line_arrays(cfg: PipelineConfig, line: str) -> tuple[np.ndarray, np.ndarray, int]:
    """Run ``cfg`` and return (view-sample instants (N,), photon times (N,), scan position) at
    ``line`` for its measured refreshes (ns, model clock)."""
    position = line_position(cfg, line)
    log = Model(cfg).run()
    sh = Showing(cfg, log).refreshes(cfg.warmup_frames, cfg.frames, np.array([position], dtype=np.int64))
    return sh.measured[:, 0].copy(), sh.photon[:, 0].copy(), position


def measured_latency(pipeline: str | Path | PipelineConfig, line: str = "middle", camera_fps: float | None = None, *,
                     headset: str | None = None, sets: Sequence[str] = (), frames: int | None = None,
                     seed: int | None = None) -> MeasuredLatency:
    """The distribution a measurement from outside would report for ``pipeline`` at ``line``
    (``first``, ``middle`` or ``last`` along the scan), for a motion starting at a random time,
    optionally read through a camera at ``camera_fps`` frames per second.

    ``pipeline``: a shipped name or TOML file, as ``vr-latency budget`` takes, combined with
    ``headset`` and ``--set`` overrides ``sets`` (``frames``/``seed`` as ``--frames``/``--seed``);
    or a loaded :class:`PipelineConfig` (then leave those out, ``frames`` may replace its
    run.frames). The run is the one ``vr-latency budget`` simulates for the same arguments (same
    seed, same refreshes), so ``view_latency_ms`` equals the budget's mean at that line.
    Raises LatencyError (one line) on bad input."""
    check_line(line, "line")
    fps = check_fps(camera_fps, "camera_fps")
    if isinstance(pipeline, PipelineConfig):
        if headset is not None or sets or seed is not None:
            raise LatencyError("measured_latency", "a loaded config takes no headset, sets or seed: load it with them")
        cfg = pipeline if frames is None else replace(pipeline, frames=int(frames))
    else:
        cfg = load_pipeline(str(pipeline), headset=headset, sets=list(sets), frames=frames, seed=seed)
    m, p, position = line_arrays(cfg, line)
    fig = distribution(m, p, fps)
    view = float((p - m).mean())
    meas = distribution(m, p, None)["mean"] if fps is not None else fig["mean"]
    return MeasuredLatency(
        pipeline=cfg.name, headset=cfg.headset or None, line=line, scan_position=position, camera_fps=fps,
        camera_frame_ms=None if fps is None else round(1e3 / fps, 4), measured_latency_ms=fig,
        view_latency_ms=_round(view), wait_ms=round(meas - view / 1e6, 4), refreshes=int(m.size))
