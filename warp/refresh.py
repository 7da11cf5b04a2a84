"""The one refresh loop of m2p's compositor: predict, wait, warp, report; idle refreshes; bands;
misses. ``warpd serve`` runs it on the monotonic clock with real warps, the simulator's
``warp.pacer = "adaptive"`` on simpy's clock with drawn warp times: the clock, the wait and the
warp are passed in, so the model of the daemon is the daemon's own loop.

:meth:`RefreshLoop.refresh` is a generator: it yields the times (int ns) it must wait until (the
driver blocks, or yields a simpy timeout, until then) and returns a :class:`Refresh`, what
happened. The driver supplies a :class:`Show`: ``take()`` decides what to show (the one place a
refresh decides it: a client frame, or None for an idle clear), ``warp(...)`` /
``warp_band(...)`` do (or draw) the warp and return when it was done (ns).
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from dataclasses import dataclass
from typing import Any, Protocol

from warp.pacing import CompositorPacer, PacerPrediction, VsyncClock, band_refresh

__all__ = ["RefreshLoop", "Refresh", "Show", "drive_blocking"]


class Show(Protocol):
    """What a refresh shows and how it is warped (the daemon's GL warps, the model's draws)."""

    def take(self) -> Any:
        """The image source for this refresh: a client frame, or None (an idle clear)."""

    def warp(self, frame: Any, n: int, vsync_ns: int, next_vsync_ns: int) -> int:
        """Warp the whole refresh ``n`` (vsync at ``vsync_ns``); returns when it was done (ns)."""

    def warp_band(self, frame: Any, band: int, deadline_ns: int, n: int, vsync_ns: int, next_vsync_ns: int) -> int:
        """Warp band ``band`` (scan order; its scanout starts at ``deadline_ns``) of refresh ``n``;
        returns when it was done (ns)."""


@dataclass(frozen=True, slots=True)
class Refresh:
    """One refresh as the loop ran it (all ns; -1: did not happen): ``pred`` (the pacer's answer),
    ``predict_at`` (when it was asked), ``n``/``vsync``/``next_vsync``, ``wake`` (when the loop
    woke), ``warp_start``, ``warp_end``, ``work`` (warp time told to the pacer: the bands' own
    times summed in continuous mode), ``frame`` (what ``take`` gave), ``learned`` (the work was a
    client frame's and trained the pacer), ``band_late`` (continuous: per band warp, done after its
    deadline), ``missed`` (the warp, or a band of it, was done after its deadline),
    ``comp_time`` (the waking pacer's budget after the report), ``budget`` (the compositor time
    the refresh was woken with: comp_time, or continuous the band budget times the band warps)."""

    pred: PacerPrediction
    predict_at: int
    n: int
    vsync: int
    next_vsync: int
    wake: int
    warp_start: int
    warp_end: int
    work: int
    frame: Any
    learned: bool
    band_late: tuple[bool, ...]
    missed: bool
    comp_time: int
    budget: int


class RefreshLoop:
    """The compositor's refresh loop over ``clock`` (a :class:`~warp.pacing.VsyncClock`, or a
    callable returning the current one: the daemon re-locks its clock after calibration),
    ``now()`` (ns) and a :class:`Show`. ``pacer`` wakes a refresh and learns each warp; with
    ``band_pacer`` and ``band_deadlines(vsync, next_vsync) -> [ns]`` the warp is continuous:
    ``band_pacer`` picks the refresh (:func:`~warp.pacing.band_refresh`, first band at
    ``first_band_ns`` after the vsync), wakes each band and learns each band's warp."""

    def __init__(self, pacer: CompositorPacer, clock: VsyncClock | Callable[[], VsyncClock], now: Callable[[], int], show: Show, *,
                 band_pacer: CompositorPacer | None = None, band_deadlines: Callable[[int, int], list[int]] | None = None,
                 first_band_ns: int = 0) -> None:
        if (band_pacer is None) != (band_deadlines is None):
            raise ValueError("a continuous loop needs both band_pacer and band_deadlines")
        self.pacer, self.now, self.show = pacer, now, show
        self._clock = clock if callable(clock) and not isinstance(clock, VsyncClock) else (lambda: clock)
        self.band_pacer, self.band_deadlines, self.first_band_ns = band_pacer, band_deadlines, int(first_band_ns)

    @property
    def waking_pacer(self) -> CompositorPacer:
        """The pacer whose lead wakes the loop: the band pacer in continuous mode."""
        return self.band_pacer if self.band_pacer is not None else self.pacer

    def refresh(self) -> Generator[int, None, Refresh]:
        """One refresh: yields the times to wait until, returns the :class:`Refresh`."""
        clock, now = self._clock(), self.now
        predict_at = now()
        if self.band_pacer is not None:
            pred = band_refresh(self.band_pacer, predict_at, clock, self.first_band_ns)
        else:
            pred = self.pacer.predict(predict_at, clock)
        v = pred.desired_present_ns
        n = clock.index_at_or_after(v)
        v_next = clock.time(n + 1)
        yield pred.wake_up_ns
        wake = now()
        frame = self.show.take()
        learn = frame is not None
        warp_start = now()
        if self.band_pacer is None:
            budget = self.pacer.comp_time_ns
            end = self.show.warp(frame, n, v, v_next)
            if end > now():
                yield end
            work = end - warp_start
            info = self.pacer.info(pred.frame_id, v, end, work, learn_work=learn)
            late: tuple[bool, ...] = ()
            missed = info.missed
        else:
            bp = self.band_pacer
            deadlines = self.band_deadlines(v, v_next)
            budget = bp.comp_time_ns * len(deadlines)
            work, flags = 0, []
            for b, deadline in enumerate(deadlines):
                yield bp.deadline(deadline)
                t0 = now()
                end = self.show.warp_band(frame, b, deadline, n, v, v_next)
                if end > now():
                    yield end
                flags.append(bp.info(pred.frame_id, deadline, end, end - t0, learn_work=learn).missed)
                work += end - t0
            end = max(end, now())
            late = tuple(flags)
            missed = any(late)
        return Refresh(pred, predict_at, n, v, v_next, wake, warp_start, end, work, frame, learn, late, missed,
                       self.waking_pacer.comp_time_ns, budget)


def drive_blocking(steps: Generator[int, None, Refresh], wait_until: Callable[[int], bool]) -> Refresh | None:
    """Run a refresh with a blocking wait: ``wait_until(t_ns)`` returns False to abandon the
    refresh (the daemon stopping); returns the :class:`Refresh`, or None when abandoned."""
    try:
        t = next(steps)
        while True:
            if not wait_until(t):
                steps.close()
                return None
            t = steps.send(None)
    except StopIteration as done:
        return done.value
