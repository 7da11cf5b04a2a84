"""The one pacing policy of m2p: vsync times, scan and photon times of scanlines, the bands of
a continuous warp and when each warp starts, for the simulator and the daemon alike.

Pure code: every function takes *now* and the display's timing as arguments and returns
integer nanoseconds; nothing here reads a clock. The simulator calls it with simpy's clock,
the compositor daemon with the monotonic clock, so the model of m2p's compositor is the
compositor's own policy.

Scan positions count scanlines along the scan direction (0 = first scanned line).
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

__all__ = ["VsyncClock", "band_edges", "band_of", "photon_delay_ns", "DisplayTiming", "late_warp_start_ns"]


class VsyncClock:
    """Vsync times of a display refreshing at ``refresh_hz`` (Hz, held as a :class:`Fraction`):
    vsync n is at ``phase_ns + floor(n * 1e9 / refresh_hz)`` ns, exactly."""

    __slots__ = ("_num", "_den", "period_ns", "phase_ns")

    def __init__(self, refresh_hz: Fraction | int | float, phase_ns: int = 0) -> None:
        hz = Fraction(refresh_hz)
        if hz <= 0:
            raise ValueError(f"refresh rate must be positive, got {refresh_hz!r}")
        # t_n = phase + floor(n * 1e9 * q / p) for hz = p / q
        self._num = 10**9 * hz.denominator
        self._den = hz.numerator
        self.period_ns = self._num / self._den
        self.phase_ns = int(phase_ns)

    @property
    def refresh_hz(self) -> Fraction:
        return Fraction(self._den * 10**9, self._num)

    def time(self, n: int) -> int:
        """The time (ns) of vsync ``n``."""
        return self.phase_ns + n * self._num // self._den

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
    and ``lines`` last. The one band geometry of m2p (model and compositor)."""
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


def late_warp_start_ns(vsync_ns: int, lead_ns: int) -> int:
    """When the warp of the refresh starting at ``vsync_ns`` (or of a band whose scanout starts
    then) begins: ``lead_ns`` before it."""
    return vsync_ns - lead_ns
