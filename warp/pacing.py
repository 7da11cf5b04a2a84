"""The one pacing policy of m2p: vsync times, scan and photon times of scanlines, the bands of
a continuous warp and when each warp starts, for the simulator and the daemon alike.

Pure code: every function takes *now* and the display's timing as arguments and returns
integer nanoseconds; nothing here reads a clock. The simulator calls it with simpy's clock,
the compositor daemon with the monotonic clock, so the model of m2p's compositor is the
compositor's own policy.

Scan positions count scanlines along the scan direction (0 = first scanned line).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from fractions import Fraction

import numpy as np

__all__ = ["VsyncClock", "period_ns", "band_edges", "band_of", "photon_delay_ns", "DisplayTiming", "panel_timing",
           "late_warp_start_ns",
           "CompositorPacer", "PacerPrediction", "PacerInfo", "client_frame", "frame_pacer", "band_pacer",
           "CALIBRATION_WARPS", "calibrated_work_ns", "BAND_CALIBRATION_HEADROOM", "band_calibration_ns", "band_refresh",
           "Feasibility", "feasibility", "client_woke_ns", "CLIENT_TIME_SMOOTHING"]


def period_ns(refresh_hz: Fraction | int | float) -> float:
    """One refresh period (ns) of a display refreshing at ``refresh_hz`` (Hz, taken as a
    :class:`Fraction`): 1e9 / refresh_hz, rounded once from the exact ratio. The one definition:
    the vsync clock's, the model's configs', the daemon's virtual display's."""
    hz = Fraction(refresh_hz)
    if hz <= 0:
        raise ValueError(f"refresh rate must be positive, got {refresh_hz!r}")
    return 10**9 * hz.denominator / hz.numerator


class VsyncClock:
    """Vsync times of a display refreshing at ``refresh_hz`` (Hz, held as a :class:`Fraction`):
    vsync n is at ``phase_ns + floor(n * 1e9 / refresh_hz)`` ns, exactly (:meth:`time`, and
    :meth:`times` for arrays of n: the one vsync arithmetic)."""

    __slots__ = ("_num", "_den", "period_ns", "phase_ns")

    def __init__(self, refresh_hz: Fraction | int | float, phase_ns: int = 0) -> None:
        hz = Fraction(refresh_hz)
        if hz <= 0:
            raise ValueError(f"refresh rate must be positive, got {refresh_hz!r}")
        # t_n = phase + floor(n * 1e9 * q / p) for hz = p / q
        self._num = 10**9 * hz.denominator
        self._den = hz.numerator
        self.period_ns = period_ns(hz)
        self.phase_ns = int(phase_ns)

    @property
    def refresh_hz(self) -> Fraction:
        return Fraction(self._den * 10**9, self._num)

    def time(self, n: int) -> int:
        """The time (ns) of vsync ``n``."""
        return self.phase_ns + n * self._num // self._den

    def times(self, n: np.ndarray) -> np.ndarray:
        """int64 times (ns) of vsyncs ``n`` (an int array, any shape), exactly as :meth:`time`
        gives them: one vectorised step while n x 1e9 x the rate's denominator fits int64, else
        one by one in Python ints."""
        idx = np.asarray(n, dtype=np.int64)
        if idx.size == 0:
            return np.zeros(idx.shape, dtype=np.int64)
        big = max(abs(int(idx.min())), abs(int(idx.max())))
        if big * self._num < 1 << 62 and abs(self.phase_ns) < 1 << 62:
            return self.phase_ns + idx * self._num // self._den
        flat = [self.time(int(i)) for i in idx.reshape(-1).tolist()]
        return np.array(flat, dtype=np.int64).reshape(idx.shape)

    def index_at_or_after(self, t_ns: int) -> int:
        """The smallest n with ``time(n) >= t_ns``."""
        return -((-(t_ns - self.phase_ns) * self._den) // self._num)

    def next(self, t_ns: int) -> int:
        """The first vsync time at or after ``t_ns``."""
        return self.time(self.index_at_or_after(t_ns))

    def locked_to(self, vsync_ns: int) -> "VsyncClock":
        """The same rate with its phase moved so that vsync 0 falls exactly at ``vsync_ns`` (a
        real vsync timestamp), so the n-th vsync after it is ``time(n)``."""
        return VsyncClock(self.refresh_hz, int(vsync_ns))


def band_edges(lines: int, bands: int) -> np.ndarray:
    """(bands + 1,) int64: the scan position where band b starts, ``ceil(b * lines / bands)``,
    and ``lines`` last. The one band geometry of m2p (model and compositor). A band count means
    one thing everywhere (the model's ``warp.bands``, ``warpd serve --continuous``): band warps a
    refresh, the *panel's* scanlines (both eyes' on a panel that scans them one after the other)
    split into that many bands."""
    if not 1 <= bands <= lines:
        raise ValueError(f"need 1 <= bands <= {lines} scanlines, got {bands}")
    b = np.arange(bands + 1, dtype=np.int64)
    return -((-b * lines) // bands)


def band_of(positions: np.ndarray, lines: int, bands: int) -> np.ndarray:
    """The band of each scan position: ``positions * bands // lines`` (the b with
    ``band_edges[b] <= position < band_edges[b + 1]``)."""
    return (np.asarray(positions, dtype=np.int64) * bands) // lines


def photon_delay_ns(processing_ns: int, buffered_frames: float, period_ns: float, switching_ns: int,
                    illumination_ns: int | None = None) -> int:
    """Time (ns) from a scanline's scanout to its photons: the display's processing, its internal
    frame buffering (``buffered_frames`` refresh periods), half the pixel switching time and, under
    low persistence, half the illumination window (``illumination_ns``; None = full persistence)."""
    delay = processing_ns + int(round(buffered_frames * period_ns)) + switching_ns // 2
    if illumination_ns is not None:
        delay += illumination_ns // 2
    return delay


@dataclass(frozen=True, slots=True)
class DisplayTiming:
    """Scanout timing of a panel of ``lines`` scanlines: after each vsync a vertical blank of
    ``vblank_ns``, then the lines scanned evenly over the rest of the refresh; photons
    ``delay_ns`` after a line's scanout (see :func:`photon_delay_ns`)."""

    lines: int
    vblank_ns: int
    delay_ns: int

    def scan_ns(self, vsync_ns, next_vsync_ns, positions):
        """Scanout time (ns) of scan ``positions`` in the refresh from ``vsync_ns`` to
        ``next_vsync_ns`` (ints or broadcastable int64 arrays)."""
        active = next_vsync_ns - vsync_ns - self.vblank_ns
        return vsync_ns + self.vblank_ns + (positions * active) // self.lines

    def photon_ns(self, vsync_ns, next_vsync_ns, positions):
        """Photon time (ns) of scan ``positions``: scanout time plus the display's delay."""
        return self.scan_ns(vsync_ns, next_vsync_ns, positions) + self.delay_ns

    def band_starts_ns(self, vsync_ns: int, next_vsync_ns: int, bands: int) -> np.ndarray:
        """(bands,) scanout time of each band's first line: the deadline of that band's warp."""
        return self.scan_ns(vsync_ns, next_vsync_ns, band_edges(self.lines, bands)[:-1])


def panel_timing(lines: int, vblank_ns: int, refresh_hz: Fraction | int | float, processing_ns: int,
                 buffered_frames: float, switching_ns: int, persistence: str, illumination_ns: int) -> DisplayTiming:
    """The :class:`DisplayTiming` of a panel from its headset values (ns, Hz): ``lines`` along the
    scan across the panel (:func:`warp.scan.panel_lines`), and photons :func:`photon_delay_ns`
    after scanout, with half the illumination window only when ``persistence`` is "low". The
    model's configs and the daemon's virtual display both build their timing here."""
    delay = photon_delay_ns(processing_ns, buffered_frames, period_ns(refresh_hz), switching_ns,
                            illumination_ns if persistence == "low" else None)
    return DisplayTiming(lines, vblank_ns, delay)


def late_warp_start_ns(vsync_ns: int, lead_ns: int) -> int:
    """When the warp of the refresh starting at ``vsync_ns`` (or of a band whose scanout starts
    then) begins: ``lead_ns`` before it."""
    return vsync_ns - lead_ns


# -- the compositor's own pacing (the daemon's wake-up; the model's warpd pipeline) --------------

@dataclass(frozen=True, slots=True)
class PacerPrediction:
    """What :meth:`CompositorPacer.predict` says for one compositor frame (all ns):
    ``wake_up_ns``: when to wake and start the warp; ``desired_present_ns``: the vsync (or band
    start) the warp must be done by; ``predicted_display_ns``: when its photons are predicted
    (present + present-to-display); ``period_ns``: the refresh period; ``lead_ns`` = present - wake."""

    frame_id: int
    wake_up_ns: int
    desired_present_ns: int
    predicted_display_ns: int
    period_ns: int
    lead_ns: int


@dataclass(frozen=True, slots=True)
class PacerInfo:
    """What happened to one predicted frame (the feedback of :meth:`CompositorPacer.info`, ns):
    ``actual_present_ns``: when the warp was done (the image could be scanned out from then on);
    ``present_margin_ns`` = desired - actual (negative: missed); ``work_ns``: compositor time spent."""

    frame_id: int
    desired_present_ns: int
    actual_present_ns: int
    present_margin_ns: int
    work_ns: int
    missed: bool
    comp_time_ns: int


class CompositorPacer:
    """When the compositor wakes for each refresh, learning from what happened (Monado's
    ``u_pacing_compositor`` habit: predict, then info; defaults from its published ones).

    The compositor wakes ``comp_time + margin`` before the vsync it targets. ``comp_time`` starts
    at ``comp_fraction`` (10 %) of the period; after a miss it grows by ``miss_fraction`` (4 %) of
    the period, that growth bounded by ``max_fraction`` (30 %). m2p adds: it never falls below
    ``work_headroom`` x the longest compositor time of the last ``history`` *learned* frames (so a
    known cost is covered before it misses), and that need may take it past 30 % when the
    *median* learned warp needs it, up to the period less the margin (a warp that typically does
    not fit in 30 % would otherwise miss every refresh: the budget follows what warps measure;
    :func:`feasibility` says when even that cannot fit);
    when frames are comfortably early it shrinks by ``relax_fraction`` of the period a frame back
    toward that need. ``info(..., learn_work=False)`` (an idle refresh: a clear, no client frame)
    applies the miss rule but leaves the work history alone, so idling does not erase what client
    frames cost. ``present_to_display_ns`` (default 4 ms) turns a present time into a display time
    where the caller has no better figure (the daemon passes its panel's own photon delay).
    Pure: time is passed in; nothing reads a clock. docs/warpd.md sets the rules beside Monado's.
    """

    def __init__(self, period_ns: float, *, present_to_display_ns: int = 4_000_000, margin_ns: int = 1_000_000,
                 comp_fraction: float = 0.10, max_fraction: float = 0.30, miss_fraction: float = 0.04,
                 relax_fraction: float = 0.005, work_headroom: float = 1.2, history: int = 60) -> None:
        if not period_ns > 0:
            raise ValueError(f"period must be positive, got {period_ns!r}")
        if not 0 < comp_fraction <= max_fraction < 1:
            raise ValueError(f"need 0 < comp_fraction <= max_fraction < 1, got {comp_fraction}, {max_fraction}")
        if margin_ns < 0 or present_to_display_ns < 0:
            raise ValueError("margin and present-to-display must be >= 0 ns")
        self.period_ns = float(period_ns)
        self.present_to_display_ns = int(present_to_display_ns)
        self.margin_ns = int(margin_ns)
        self.min_comp_ns = int(round(comp_fraction * period_ns))
        self.max_comp_ns = int(round(max_fraction * period_ns))
        self.need_cap_ns = max(self.max_comp_ns, int(period_ns) - self.margin_ns)
        self.miss_step_ns = int(round(miss_fraction * period_ns))
        self.relax_step_ns = int(round(relax_fraction * period_ns))
        self.work_headroom = float(work_headroom)
        self._comp_ns = self.min_comp_ns
        self._work: list[int] = []
        self._history = int(history)
        self._frame_id = -1
        self._last_present = None  # never target the same present twice
        self.missed = 0
        self.frames = 0

    @property
    def comp_time_ns(self) -> int:
        """The compositor time currently budgeted (ns)."""
        return self._comp_ns

    @property
    def lead_ns(self) -> int:
        """How long before its deadline the compositor wakes: comp_time + margin (ns)."""
        return self._comp_ns + self.margin_ns

    def _need_ns(self) -> int:
        """The compositor time the learned warps need: ``work_headroom`` x the longest of them; past
        ``max_fraction`` (30 %) ``work_headroom`` x their median instead (a warp that typically does
        not fit 30 % is followed; one slow warp, on a shared CPU usually a preemption, does not
        take the budget past 30 %), at most the period less the margin."""
        if not self._work:
            return 0
        need = int(round(max(self._work) * self.work_headroom))
        if need > self.max_comp_ns:
            need = max(self.max_comp_ns, int(round(float(np.median(self._work)) * self.work_headroom)))
        return min(self.need_cap_ns, need)

    @property
    def work_ns(self) -> tuple[int, ...]:
        """The learned compositor times (ns) of the last ``history`` frames, oldest first."""
        return tuple(self._work)

    def observe_work(self, work_ns: int) -> None:
        """Learn a compositor time (ns) without a frame (e.g. a calibration warp before the first
        refresh); comp_time rises to cover it, within the bounds."""
        self._work.append(int(work_ns))
        del self._work[:-self._history]
        self._comp_ns = max(self._comp_ns, self._need_ns())

    def predict(self, now_ns: int, clock: VsyncClock) -> PacerPrediction:
        """The next frame: the first vsync whose wake-up (vsync - lead) is at or after ``now_ns``
        and later than the previous prediction's."""
        lead = self.lead_ns
        n = clock.index_at_or_after(now_ns + lead)
        present = clock.time(n)
        if self._last_present is not None and present <= self._last_present:
            n = clock.index_at_or_after(self._last_present + 1)
            present = clock.time(n)
        self._last_present = present
        self._frame_id += 1
        return PacerPrediction(self._frame_id, present - lead, present, present + self.present_to_display_ns,
                               int(round(clock.period_ns)), lead)

    def deadline(self, deadline_ns: int) -> int:
        """When to wake for a deadline that is not a vsync (a band start): deadline - lead (ns)."""
        return late_warp_start_ns(deadline_ns, self.lead_ns)

    def info(self, frame_id: int, desired_present_ns: int, actual_present_ns: int, work_ns: int,
             learn_work: bool = True) -> PacerInfo:
        """Feed back what happened to frame ``frame_id`` and adapt comp_time (see the class);
        ``learn_work`` False: the work is not a client frame's (an idle clear) and is not learned."""
        margin = int(desired_present_ns) - int(actual_present_ns)
        missed = margin < 0
        self.frames += 1
        if learn_work:
            self._work.append(int(work_ns))
            del self._work[:-self._history]
        need = self._need_ns()
        comp = self._comp_ns
        if missed:
            self.missed += 1
            comp = max(comp, min(comp + self.miss_step_ns, self.max_comp_ns))
        elif margin > self.margin_ns + self.relax_step_ns and comp > need:
            comp -= self.relax_step_ns
        self._comp_ns = max(comp, need, self.min_comp_ns)
        return PacerInfo(frame_id, int(desired_present_ns), int(actual_present_ns), margin, int(work_ns), missed, self._comp_ns)


# -- the compositor's pacers as the daemon builds them (the model builds the same ones) -----------

CALIBRATION_WARPS = 8
"""Warps the compositor times before its first refresh; the first two (shader compilation, first
use) are dropped and the median of the rest seeds the pacer (:func:`calibrated_work_ns`)."""
BAND_CALIBRATION_HEADROOM = 1.5
"""A band's calibrated share of a refresh's warp is budgeted this many times over: fixed per-draw
costs do not shrink with the band."""


def calibrated_work_ns(times_ns) -> int:
    """The calibrated compositor time (ns) from :data:`CALIBRATION_WARPS` timed warps: the median
    of all but the first two."""
    times = [int(t) for t in times_ns]
    if len(times) < 3:
        raise ValueError(f"need at least 3 calibration warps, got {len(times)}")
    return int(np.median(times[2:]))


def frame_pacer(period_ns: float, present_to_display_ns: int, margin_ns: int = 1_000_000) -> CompositorPacer:
    """The pacer of one warp per refresh (and of a continuous warp's refresh): Monado's defaults,
    the panel's own photon delay as present-to-display."""
    return CompositorPacer(period_ns, present_to_display_ns=present_to_display_ns, margin_ns=margin_ns)


def band_pacer(period_ns: float, bands_per_refresh: int, present_to_display_ns: int, margin_ns: int = 1_000_000) -> CompositorPacer:
    """The pacer of a continuous warp's bands (``bands_per_refresh`` band warps a refresh, both
    eyes' counted on a sequential panel): a band's slot is ``period / bands_per_refresh``; its warp
    costs a larger share of that slot than a frame's warp of its period (fixed per-draw costs), so
    its budget may grow to 75 % of the slot in 10 % steps after a miss, the margin at most a
    quarter of the slot."""
    slot = period_ns / bands_per_refresh
    return CompositorPacer(slot, present_to_display_ns=present_to_display_ns, margin_ns=min(margin_ns, int(slot // 4)),
                           max_fraction=0.75, miss_fraction=0.10)


def band_calibration_ns(work_ns: int, band_warps: int) -> int:
    """What a continuous warp's band pacer is seeded with (ns): a band's share of a calibrated
    refresh's warp time ``work_ns`` (``band_warps`` band warps a refresh) times
    :data:`BAND_CALIBRATION_HEADROOM`."""
    return int(work_ns / band_warps * BAND_CALIBRATION_HEADROOM)


def band_refresh(bands: CompositorPacer, now_ns: int, clock: VsyncClock, first_band_ns: int) -> PacerPrediction:
    """Continuous warp: the next refresh, chosen by the band pacer: the first vsync v whose first
    band (scanout from ``v + first_band_ns``, the vertical blank) can still be woken for, ``v +
    first_band_ns - lead >= now``; its ``wake_up_ns`` is that first band's wake-up. (A refresh
    pacer with a whole warp's lead before the vsync would ask the loop to wake for the next
    refresh before the last bands of this one are done, and skip refreshes.)"""
    pred = bands.predict(now_ns - first_band_ns, clock)
    return replace(pred, wake_up_ns=pred.wake_up_ns + first_band_ns)


def client_frame(now_ns: int, clock: VsyncClock, compositor_lead_ns: int, app_time_ns: int, margin_ns: int,
                 last_index: int = -1) -> tuple[int, int]:
    """Which refresh a client asking now should render for, and when it should start (the answer
    to xrWaitFrame): the first vsync n after ``last_index`` with ``time(n) - compositor_lead -
    app_time - margin >= now``; returns ``(n, wake_ns)`` with ``wake_ns`` = that start time
    (``now`` if it has already come). ``app_time_ns``: the client's own frame time (the daemon
    measures it from when the client's wait returned, the later of the answer and the wakeTime it
    was given, to its END_FRAME, smoothed: Monado's ``u_pacing_app`` times from the wake-up too).
    A client that keeps to it gets ``display - wake`` = (display - vsync) + compositor lead +
    app_time + margin."""
    before = compositor_lead_ns + app_time_ns + margin_ns
    n = max(clock.index_at_or_after(now_ns + before), last_index + 1)
    return n, max(now_ns, clock.time(n) - before)


# -- feasibility: can the warp fit at all ---------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Feasibility:
    """Whether a warp fits its slot: ``work_p99_ns`` (p99 of the recent warps, ns) + ``margin_ns``
    <= ``slot_ns`` (the period, or a band's slot in continuous mode). ``fit_scale``: the factor the
    pixel count would need to shrink by for it to fit (warp time taken as proportional to pixels;
    1.0 when it fits)."""

    feasible: bool
    work_p99_ns: int
    margin_ns: int
    slot_ns: int

    @property
    def fit_scale(self) -> float:
        room = self.slot_ns - self.margin_ns
        if self.feasible or self.work_p99_ns <= 0:
            return 1.0
        return max(room, 0) / self.work_p99_ns


def feasibility(work_ns, margin_ns: int, slot_ns: float) -> Feasibility:
    """:class:`Feasibility` of warps that took ``work_ns`` (ns, the recent ones) in slots of
    ``slot_ns`` with ``margin_ns`` to spare."""
    w = np.asarray(list(work_ns), dtype=np.float64)
    p99 = int(np.percentile(w, 99)) if w.size else 0
    return Feasibility(p99 + int(margin_ns) <= slot_ns, p99, int(margin_ns), int(slot_ns))


CLIENT_TIME_SMOOTHING = 0.1
"""Weight of a client's newest frame time in its smoothed frame time (an exponential average)."""


def client_woke_ns(answered_ns: int, wake_ns: int) -> int:
    """When a client's wait for a frame returned (ns): the later of when the daemon answered its
    WAIT_FRAME and the ``wakeTime`` it was told to sleep until (xrWaitFrame sleeps until then). A
    client's frame time is timed from here to its END_FRAME, as Monado's ``u_pacing_app`` times an
    application from its wake-up: the sleep it was asked for is not its work."""
    return max(int(answered_ns), int(wake_ns))
