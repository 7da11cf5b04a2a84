"""The virtual display of ``warpd serve``: a headset config (with ``--set`` overrides) turned into
the panel the compositor draws (:class:`warp.eye.DisplaySpec`) and the scanout and photon timing
the model uses (:class:`warp.pacing.DisplayTiming`), so the daemon's photon times are the model's.

``--set section.key=value`` overrides a headset key as in ``vr-latency`` (checked by the one
headset loader, configs.headsets), for example ``--set display.width_px=540``.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

from configs.headsets import load_headset
from warp.errors import WarpError
from warp.eye import DisplaySpec, Fov
from warp.scan import panel_lines, scanline_count
from warp.pacing import DisplayTiming, VsyncClock, panel_timing, period_ns

__all__ = ["VirtualDisplay", "load_display", "MAX_REFRESH_HZ"]

MAX_REFRESH_HZ = 1000.0
"""Fastest virtual display refresh (Hz): beyond any panel; the loop's wake-up costs set the limit."""


@dataclass(frozen=True)
class VirtualDisplay:
    """One headset's panel: ``spec`` per eye (size, fov, scan direction, refresh), ``timing`` of the
    whole panel (scan positions across both eyes when they are scanned one after the other),
    ``eyes`` (simultaneous | sequential), the refresh as a Fraction, and the config's name."""

    spec: DisplaySpec
    timing: DisplayTiming
    eyes: str
    refresh_hz: Fraction
    name: str
    path: str

    @property
    def period_ns(self) -> float:
        """One refresh period, ns (:func:`warp.pacing.period_ns`)."""
        return period_ns(self.refresh_hz)

    def clock(self, phase_ns: int = 0) -> VsyncClock:
        return VsyncClock(self.refresh_hz, phase_ns)

    @property
    def eye_lines(self) -> int:
        """Scanlines of one eye along the scan direction."""
        s = self.spec
        return scanline_count(s.width_px, s.height_px, s.scan_direction)

    def eye_offset(self, eye: int) -> int:
        """Scan position of eye ``eye``'s (0 left, 1 right) first line on the panel: 0 for both when
        the eyes are scanned simultaneously; sequential panels scan the eye on the side the scan
        starts from first (right-to-left: the right eye first)."""
        if self.eyes != "sequential":
            return 0
        first = 1 if self.spec.scan_direction in ("right-to-left", "bottom-to-top") else 0
        return 0 if eye == first else self.eye_lines


def load_display(headset: str = "dk2", sets: list[str] | tuple[str, ...] = ()) -> VirtualDisplay:
    """The virtual display of headset ``headset`` (a shipped name or a TOML file) with ``sets``
    (``--set section.key=value``), read with the one validated headset loader
    (:func:`configs.headsets.load_headset`): a bad value is a one-line ConfigError naming the
    file (or ``--set``) and the key."""
    h = load_headset(headset, sets=tuple(sets))
    h.require("display.width_px", "display.height_px", "display.refresh_hz", why="warpd's virtual display")
    refresh = float(h.get("display.refresh_hz"))
    if refresh > MAX_REFRESH_HZ:
        raise WarpError("display.refresh_hz", f"must be at most {MAX_REFRESH_HZ:g} Hz for warpd's virtual display, got {refresh:g}")
    fov = h.get("display.fov_deg") or {"left": -45.0, "right": 45.0, "up": 45.0, "down": -45.0}
    spec = DisplaySpec(int(h.get("display.width_px")), int(h.get("display.height_px")),
                       Fov.from_degrees(fov["left"], fov["right"], fov["up"], fov["down"]),
                       h.get("scanout.direction"), refresh, h.label)
    hz = spec.refresh
    period = spec.period_ns
    vblank = int(round(h.get("scanout.vblank_ms") * 1e6))
    if vblank >= period:
        where = "--set" if any(x.strip().startswith("scanout.vblank_ms") or x.strip().startswith("display.refresh_hz") for x in sets) else str(h.path)
        raise WarpError(f"{where}: scanout.vblank_ms", f"must be shorter than the frame period ({period / 1e6:.3f} ms)")
    eyes = h.get("scanout.eyes")
    timing = panel_timing(panel_lines(spec.width_px, spec.height_px, spec.scan_direction, eyes), vblank, hz,
                          int(round(h.get("display.processing_ms") * 1e6)), h.get("display.buffered_frames"),
                          int(round(h.get("display.switching_ms") * 1e6)), h.get("display.persistence"),
                          int(round(h.get("display.illumination_ms") * 1e6)))
    return VirtualDisplay(spec, timing, eyes, hz, spec.name, str(h.path))
