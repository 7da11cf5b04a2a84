"""TEMPORARY stand-in for main's warp/pacing.py (the lead's "pacing:" commits replace it at merge).

Only the names issue 7 uses, with the API of /work/wt/notes/FOUNDATION.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

__all__ = ["VsyncClock", "band_edges", "band_of", "photon_delay_ns", "DisplayTiming", "late_warp_start_ns"]


class VsyncClock:
    __slots__ = ("_num", "_den", "period_ns", "phase_ns")

    def __init__(self, refresh_hz: Fraction, phase_ns: int = 0) -> None:
        hz = Fraction(refresh_hz)
        self._num = 10**9 * hz.denominator
        self._den = hz.numerator
        self.period_ns = self._num / self._den
        self.phase_ns = int(phase_ns)

    def time(self, n: int) -> int:
        return self.phase_ns + n * self._num // self._den

    def index_at_or_after(self, t_ns: int) -> int:
        return -((-(t_ns - self.phase_ns) * self._den) // self._num)

    def next(self, t_ns: int) -> int:
        return self.time(self.index_at_or_after(t_ns))


def band_edges(lines: int, bands: int) -> np.ndarray:
    b = np.arange(bands + 1, dtype=np.int64)
    return -((-b * lines) // bands)


def band_of(positions, lines: int, bands: int) -> np.ndarray:
    return (np.asarray(positions, dtype=np.int64) * bands) // lines


def photon_delay_ns(processing_ns: int, buffered_frames: int, period_ns: float, switching_ns: int, illumination_ns: int | None = None) -> int:
    d = processing_ns + int(round(buffered_frames * period_ns)) + switching_ns // 2
    if illumination_ns is not None:
        d += illumination_ns // 2
    return d


@dataclass(frozen=True)
class DisplayTiming:
    lines: int
    vblank_ns: int
    delay_ns: int

    def scan_ns(self, vsync_ns, next_vsync_ns, positions):
        v = np.asarray(vsync_ns, dtype=np.int64)
        nx = np.asarray(next_vsync_ns, dtype=np.int64)
        active = nx - v - self.vblank_ns
        return v + self.vblank_ns + np.asarray(positions, dtype=np.int64) * active // self.lines

    def photon_ns(self, vsync_ns, next_vsync_ns, positions):
        return self.scan_ns(vsync_ns, next_vsync_ns, positions) + self.delay_ns

    def band_starts_ns(self, vsync_ns, next_vsync_ns, bands):
        return self.scan_ns(vsync_ns, next_vsync_ns, band_edges(self.lines, bands)[:-1])


def late_warp_start_ns(vsync_ns: int, lead_ns: int) -> int:
    return vsync_ns - lead_ns
