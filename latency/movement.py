"""Movement onset and effective latency from the closed loop (what Warburton et al. 2023 measured
with a camera on real headsets, here from the model and a head trace).

The head trace is the ground truth (:class:`latency.trace_input.TraceInput`); the closed loop
(:func:`latency.registration.registration`) says which orientation the middle line along the
scan shows at each of its photon times. On the trace's clock:

* **Movement onsets** (:class:`OnsetRule`): the head *still* (angular speed below
  ``still_deg_s``, measured over 10 ms on a 1 ms grid, for at least ``still_ms``), then
  *turning*: the *rest* orientation is the last still instant's, and the true onset is the
  instant the head is ``onset_deg`` away from it, which must come within ``within_ms`` of the
  rest (a sudden movement, not a drift). Defaults: 10 deg/s, 200 ms, 2 deg, 300 ms.
* **Onset latency** of one movement: from the true onset until the displayed orientation (at
  the middle line's photon times) is ``onset_deg`` away from the same rest orientation: the same
  quantity and threshold on both sides. Without prediction it is the view latency plus the wait
  for the pipeline's next sample (between the view latency and the view latency plus one
  sampling period).
* **Effective latency** at a time ``since`` after the onset: the lag L (from ``-100`` to
  ``+200`` ms) that best aligns displayed with true orientation over the true-time window
  ``onset + since ± window_ms / 2`` (default 50 ms): the mean squared angle between each displayed
  orientation at photon time p (p - L in the window) and the true orientation at p - L, least;
  found on a 0.5 ms grid, refined to 0.02 ms. Without prediction it is the view latency (the
  display at p is the truth at p - view latency); with prediction it falls once the predictor
  has the movement's velocity.

Onsets whose span (from 125 ms before to ``since`` 300 ms + window + 200 ms after) is not all
inside the run are left out. Times inside are int ns; figures out are ms.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from devices.pose import angles_between_deg
from latency.config import PipelineConfig, load_pipeline
from latency.errors import LatencyError
from latency.measure_model import distribution, line_position
from latency.onsets import stats_ms
from latency.registration import Chunk, Loop, registration
from latency.trace_input import TraceInput, load_input

__all__ = ["OnsetRule", "Onsets", "find_onsets", "Movement", "movement", "onset_latencies", "effective_latencies",
           "SINCE_MS", "LAG_RANGE_MS", "load_config"]

MS = 1_000_000
GRID_NS = MS                   # onsets are looked for on a 1 ms grid of the true orientation
SPEED_NS = 10 * MS             # the angular speed is the angle turned over 10 ms
SINCE_MS = tuple(range(0, 301, 10))
"""Times since onset (ms) at which the effective latency is given."""
LAG_RANGE_MS = (-100.0, 200.0)
"""Lags searched for the effective latency (ms): negative = the display ahead of the head."""
COARSE_MS, FINE_MS = 0.5, 0.02


@dataclass(frozen=True)
class OnsetRule:
    """When a movement starts: still (below ``still_deg_s`` deg/s for ``still_ms``), then
    ``onset_deg`` degrees from the rest orientation within ``within_ms`` ms of it; the effective
    latency's window is ``window_ms`` wide."""

    still_deg_s: float = 10.0
    still_ms: float = 200.0
    onset_deg: float = 2.0
    within_ms: float = 300.0
    window_ms: float = 50.0

    def check(self) -> "OnsetRule":
        for name, lo, hi in (("still_deg_s", 0.01, 10_000), ("still_ms", 10, 60_000), ("onset_deg", 0.01, 90),
                             ("within_ms", 1, 60_000), ("window_ms", 5, 1_000)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise LatencyError(f"--{name.replace('_', '-')}", f"must be from {lo:g} to {hi:g}, got {v!r}")
        return self

    def json(self) -> dict[str, float]:
        return {"still_deg_s": self.still_deg_s, "still_ms": self.still_ms, "onset_deg": self.onset_deg,
                "within_ms": self.within_ms, "window_ms": self.window_ms}

    def says(self) -> str:
        return (f"still below {self.still_deg_s:g} deg/s for {self.still_ms:g} ms, then {self.onset_deg:g} deg from "
                f"rest within {self.within_ms:g} ms")


@dataclass(frozen=True)
class Onsets:
    """Movement onsets on the trace's clock: ``t_ns`` (M,) the true onsets, ``rest_ns`` (M,) the
    last still instants and ``rest`` (M, 4) the orientations there."""

    t_ns: np.ndarray
    rest_ns: np.ndarray
    rest: np.ndarray

    def __len__(self) -> int:
        return int(self.t_ns.size)


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(start, end) indices (end exclusive) of the runs of True in ``mask``."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def find_onsets(ti: TraceInput, rule: OnsetRule = OnsetRule(), start_ns: int | None = None,
                end_ns: int | None = None) -> Onsets:
    """Movement onsets of the true head in ``[start_ns, end_ns]`` (trace clock; default the
    whole trace) by ``rule`` (see the module docstring)."""
    a = ti.first_ns if start_ns is None else int(start_ns)
    b = ti.last_ns if end_ns is None else int(end_ns)
    t = np.arange(a, b + 1, GRID_NS, dtype=np.int64)
    empty = Onsets(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 4)))
    lag = SPEED_NS // GRID_NS
    if t.size <= lag + 1:
        return empty
    q = ti.truth(t)
    speed = np.full(t.size, np.inf)
    speed[lag:] = angles_between_deg(q[lag:], q[:-lag]) / (SPEED_NS / 1e9)
    starts, ends = _runs(speed < rule.still_deg_s)
    need = int(math.ceil(rule.still_ms * MS / GRID_NS))
    within = int(rule.within_ms * MS // GRID_NS)
    thr = rule.onset_deg
    t_on, t_rest, rests = [], [], []
    for s, e in zip(starts.tolist(), ends.tolist()):
        if e - s < need or e >= t.size:
            continue
        r = e - 1                               # the last still instant
        seg = q[r:min(t.size, r + within + 1)]
        ang = angles_between_deg(seg, np.broadcast_to(q[r], seg.shape))
        hit = np.flatnonzero(ang >= thr)
        if hit.size == 0:
            continue
        i = r + int(hit[0])
        lo, hi = int(t[i - 1]), int(t[i])       # bisect the crossing to the nanosecond
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if angles_between_deg(ti.truth(np.array([mid]))[0], q[r]) >= thr:
                hi = mid
            else:
                lo = mid
        t_on.append(hi)
        t_rest.append(int(t[r]))
        rests.append(q[r])
    if not t_on:
        return empty
    return Onsets(np.array(t_on, np.int64), np.array(t_rest, np.int64), np.array(rests))


def onset_latencies(onsets: Onsets, photon_ns: np.ndarray, display: np.ndarray, onset_deg: float,
                    display_deg: float | None = None) -> np.ndarray:
    """(M,) ns from each true onset until the first displayed orientation (``display`` (N, 4) at
    ``photon_ns`` (N,), trace clock, in order) after its rest that is ``onset_deg`` from the rest
    orientation (``display_deg``: another threshold for the display, only to show in the tests
    that unlike thresholds bias the figure); NaN where the display never gets there in the run."""
    thr = onset_deg if display_deg is None else display_deg
    out = np.full(len(onsets), np.nan)
    for j in range(len(onsets)):
        i0 = int(np.searchsorted(photon_ns, onsets.rest_ns[j], side="right"))
        d = display[i0:]
        ang = angles_between_deg(d, np.broadcast_to(onsets.rest[j], d.shape))
        hit = np.flatnonzero(ang >= thr)
        if hit.size:
            out[j] = float(photon_ns[i0 + hit[0]] - onsets.t_ns[j])
    return out


def effective_latencies(ti: TraceInput, onsets: Onsets, photon_ns: np.ndarray, display: np.ndarray,
                        window_ms: float = 50.0, since_ms: Sequence[float] = SINCE_MS) -> np.ndarray:
    """(M, S) ns: for each onset and each time since it, the lag that best aligns the displayed
    orientations (``display`` (N, 4) at ``photon_ns`` (N,), trace clock) with the true ones over
    the true-time window ``onset + since ± window / 2`` (see the module docstring)."""
    half = window_ms * MS / 2
    since = np.asarray(since_ms, dtype=np.float64) * MS
    lo_l, hi_l = LAG_RANGE_MS[0] * MS, LAG_RANGE_MS[1] * MS
    coarse = np.arange(lo_l, hi_l + 1, COARSE_MS * MS)
    out = np.full((len(onsets), since.size), np.nan)
    for j in range(len(onsets)):
        t0 = float(onsets.t_ns[j])
        a = int(np.searchsorted(photon_ns, t0 - half + lo_l, side="left"))
        b = int(np.searchsorted(photon_ns, t0 + since[-1] + half + hi_l, side="right"))
        p, d = photon_ns[a:b].astype(np.float64), display[a:b]
        if p.size == 0:
            continue

        def sq(lags: np.ndarray, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
            """(n, L) squared angle between each display (of ``rows``) and the truth ``lag``
            before its photon."""
            tt = np.rint(p[rows, None] - lags[None, :]).astype(np.int64)
            truth = ti.truth(tt)
            return angles_between_deg(np.broadcast_to(d[rows, None, :], truth.shape), truth) ** 2

        def best(err: np.ndarray, lags: np.ndarray, centre: float, rows: np.ndarray | slice = slice(None)) -> float:
            inside = np.abs(p[rows, None] - lags[None, :] - centre) <= half
            n = inside.sum(axis=0)
            cost = np.where(n > 0, (err * inside).sum(axis=0) / np.maximum(n, 1), np.inf)
            return float(lags[int(np.argmin(cost))]) if np.isfinite(cost).any() else math.nan

        err = sq(coarse)
        for s, c in enumerate((t0 + since).tolist()):
            l0 = best(err, coarse, c)
            if math.isnan(l0):
                continue
            fine = np.arange(l0 - COARSE_MS * MS, l0 + COARSE_MS * MS + 1, FINE_MS * MS)
            # only the displays any of the fine lags can bring into the window
            rows = np.flatnonzero(np.abs(p - l0 - c) <= half + COARSE_MS * MS + 1)
            out[j, s] = best(sq(fine, rows), fine, c, rows)
    return out


@dataclass
class Movement:
    """One strategy (pipeline and predictor) on one trace: the onsets used, their onset latency
    and effective latency, and for reference the model's view latency at the middle line and what
    a measurement of movements at random times would read there (:mod:`latency.measure_model`).

    ``onset_ns`` (M,): true onsets (trace clock); ``onset_latency_ns`` (M,), ``effective_ns``
    (M, S) at ``since_ms`` (S,); ``photon_ns``/``measured_ns``/``display`` the middle line's
    photon times, view-sample instants (trace clock) and displayed orientations per refresh."""

    pipeline: str
    cfg: PipelineConfig
    predictor: str
    trace: str
    rule: OnsetRule
    scan_position: int
    view_latency_ms: float
    model_ms: dict[str, float]
    onset_ns: np.ndarray
    onset_latency_ns: np.ndarray
    effective_ns: np.ndarray
    since_ms: tuple[float, ...]
    found: int
    photon_ns: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))
    measured_ns: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))
    display: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 4)))

    @property
    def strategy(self) -> str:
        return self.pipeline if self.predictor == "none" else f"{self.pipeline} + {self.predictor}"

    def effective_json(self) -> list[dict[str, float]]:
        out = []
        for s, col in zip(self.since_ms, self.effective_ns.T):
            st = stats_ms(col, digits=4)
            out.append({"since_onset_ms": float(s), "p50": st["p50"], "mean": st["mean"]})
        return out

    def to_json(self) -> dict:
        """The JSON object of ``vr-latency movement --json`` for this strategy."""
        return {"pipeline": self.pipeline, "headset": self.cfg.headset or None, "predictor": self.predictor,
                "line": "middle", "scan_position": self.scan_position, "onsets": int(self.onset_ns.size),
                "onsets_found": self.found, "onsets_not_shown": int(np.isnan(self.onset_latency_ns).sum()),
                "onset_latency_ms": stats_ms(self.onset_latency_ns, digits=4),
                "effective_latency_ms": self.effective_json(), "view_latency_ms": self.view_latency_ms,
                "model_measured_latency_ms": self.model_ms}


def load_config(pipeline: str | Path | PipelineConfig, headset: str | None = None, sets: Sequence[str] = (),
                seed: int | None = None) -> PipelineConfig:
    """The config :func:`movement` runs: ``pipeline`` with ``headset`` and ``sets``, measuring
    three lines (the middle line is the same whatever odd ``report.lines``); a loaded config as
    it is."""
    if isinstance(pipeline, PipelineConfig):
        return pipeline
    return load_pipeline(str(pipeline), headset=headset, sets=[*sets, "report.lines=3"], seed=seed)


def movement(pipeline: str | Path | PipelineConfig, trace: str | Path | TraceInput, *, predict: str | None = None,
             headset: str | None = None, sets: Sequence[str] = (), seed: int | None = None,
             start_s: float = 0.0, seconds: float | None = None, rule: OnsetRule = OnsetRule(),
             progress: Callable[[float], None] | None = None) -> Movement:
    """Replay ``trace`` through ``pipeline`` (closed loop, :func:`latency.registration.registration`)
    and measure the onset and effective latency of every movement onset at the middle line
    (``predict`` None: the pipeline's ``run.predict``). Raises LatencyError (one line) on bad input, and when the trace has no movement onset
    (``where``: the trace)."""
    rule.check()
    cfg = load_config(pipeline, headset, sets, seed)
    noise = float(cfg.values.get("sensor.noise_deg", 0.0) or 0.0)
    ti = trace if isinstance(trace, TraceInput) else load_input(trace, noise_deg=noise, seed=cfg.seed)
    position = line_position(cfg, "middle")
    got: dict[str, list] = {"p": [], "m": [], "d": []}

    def keep(loop: Loop, c: Chunk) -> None:
        col = int(np.flatnonzero(c.shown.positions == position)[0])
        got["p"].append(loop.origin + c.shown.photon[:, col])
        got["m"].append(loop.origin + c.shown.measured[:, col])
        got["d"].append(c.display[:, col].copy())

    res = registration(cfg, ti, predict=predict, start_s=start_s, seconds=seconds, progress=progress, on_chunk=keep)
    photon, measured, display = (np.concatenate(got[k]) for k in ("p", "m", "d"))
    start_ns = ti.first_ns + int(round(res.start_s * 1e9))
    end_ns = ti.first_ns + int(round(res.end_s * 1e9))
    found = find_onsets(ti, rule, start_ns, end_ns)
    if len(found) == 0:
        raise LatencyError(ti.path, f"no movement onset in {res.start_s:g}–{res.end_s:g} s ({rule.says()}): "
                                    "nothing to measure")
    # keep onsets whose whole analysis span lies inside the run's photon times
    half = rule.window_ms * MS / 2
    lo = found.t_ns - half + LAG_RANGE_MS[0] * MS
    hi = found.t_ns + SINCE_MS[-1] * MS + half + LAG_RANGE_MS[1] * MS
    ok = (lo >= photon[0]) & (hi <= photon[-1]) & (found.rest_ns >= measured[0])
    used = Onsets(found.t_ns[ok], found.rest_ns[ok], found.rest[ok])
    if len(used) == 0:
        raise LatencyError(ti.path, f"{len(found)} movement onset(s) found, none with "
                                    f"{(SINCE_MS[-1] + rule.window_ms / 2 + LAG_RANGE_MS[1]):g} ms of the run after it "
                                    "and 125 ms before: replay a longer stretch")
    lat = onset_latencies(used, photon, display, rule.onset_deg)
    eff = effective_latencies(ti, used, photon, display, rule.window_ms)
    p, m = photon - photon[0], measured - photon[0]
    model = distribution(m, p)
    return Movement(pipeline=cfg.name, cfg=cfg, predictor=res.predictor, trace=ti.path, rule=rule,
                    scan_position=position, view_latency_ms=res.view_latency_ms["middle"]["mean"],
                    model_ms=model, onset_ns=used.t_ns, onset_latency_ns=lat, effective_ns=eff,
                    since_ms=tuple(float(s) for s in SINCE_MS), found=len(found),
                    photon_ns=photon, measured_ns=measured, display=display)
