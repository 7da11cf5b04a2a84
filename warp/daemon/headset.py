"""The virtual display of ``warpd serve``: a headset config (with ``--set`` overrides) turned into
the panel the compositor draws (:class:`warp.eye.DisplaySpec`) and the scanout and photon timing
the model uses (:class:`warp.pacing.DisplayTiming`), so the daemon's photon times are the model's.

``--set section.key=value`` overrides a headset key as in ``vr-latency`` (the value read as TOML,
else as a bare string), for example ``--set display.width_px=540``. Only the headset sections
(``display``, ``scanout``, ``sensor``) exist here.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import configs
from warp.errors import WarpError
from warp.eye import DisplaySpec, Fov
from warp.pacing import DisplayTiming, VsyncClock, photon_delay_ns

__all__ = ["VirtualDisplay", "load_display", "HEADSET_SECTIONS", "MAX_REFRESH_HZ"]

HEADSET_SECTIONS = ("display", "scanout", "sensor")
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
        return 1e9 / float(self.refresh_hz)

    def clock(self, phase_ns: int = 0) -> VsyncClock:
        return VsyncClock(self.refresh_hz, phase_ns)

    @property
    def eye_lines(self) -> int:
        """Scanlines of one eye along the scan direction."""
        s = self.spec
        return s.height_px if s.scan_direction in ("top-to-bottom", "bottom-to-top") else s.width_px

    def eye_offset(self, eye: int) -> int:
        """Scan position of eye ``eye``'s (0 left, 1 right) first line on the panel: 0 for both when
        the eyes are scanned simultaneously; sequential panels scan the eye on the side the scan
        starts from first (right-to-left: the right eye first)."""
        if self.eyes != "sequential":
            return 0
        first = 1 if self.spec.scan_direction in ("right-to-left", "bottom-to-top") else 0
        return 0 if eye == first else self.eye_lines


def _apply_sets(table: dict[str, Any], sets: list[str] | tuple[str, ...]) -> None:
    for item in sets:
        key, sep, raw = item.partition("=")
        key = key.strip()
        section, dot, name = key.partition(".")
        if not sep or not dot or not name:
            raise WarpError(f"--set {item}", "expected section.key=value (e.g. display.width_px=540)")
        if section not in HEADSET_SECTIONS:
            raise WarpError(f"--set {key}", f"unknown section; headset keys are in {', '.join(HEADSET_SECTIONS)}")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        sec = table.setdefault(section, {})
        if name not in sec and section != "sensor":
            known = ", ".join(sorted(sec)) or "none"
            raise WarpError(f"--set {key}", f"unknown key (the headset's {section} keys: {known})")
        sec[name] = value


def _num(table: dict[str, Any], key: str, where: str, default: float | None = None, *, minimum: float = 0.0, maximum: float = 1e4) -> float:
    section, name = key.split(".")
    v = table.get(section, {}).get(name, default)
    if v is None:
        raise WarpError(f"{where}: {key}", "missing")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not minimum <= v <= maximum:
        raise WarpError(f"{where}: {key}", f"must be a number in [{minimum:g}, {maximum:g}], got {v!r}")
    return float(v)


def load_display(headset: str = "dk2", sets: list[str] | tuple[str, ...] = ()) -> VirtualDisplay:
    """The virtual display of headset ``headset`` (a shipped name or a TOML file) with ``sets``."""
    path, table = configs.load("headsets", headset)
    where = "--set" if sets else str(path)
    _apply_sets(table, sets)
    d, s = table.get("display", {}), table.get("scanout", {})
    refresh = _num(table, "display.refresh_hz", where, minimum=1.0, maximum=MAX_REFRESH_HZ)
    width = _num(table, "display.width_px", where, minimum=1, maximum=16384)
    height = _num(table, "display.height_px", where, minimum=1, maximum=16384)
    if width != int(width) or height != int(height):
        raise WarpError(f"{where}: display.width_px", f"sizes must be whole pixels, got {width}x{height}")
    fov = d.get("fov_deg", {"left": -45.0, "right": 45.0, "up": 45.0, "down": -45.0})
    try:
        fov = Fov.from_degrees(float(fov["left"]), float(fov["right"]), float(fov["up"]), float(fov["down"]))
    except (KeyError, TypeError, ValueError):
        raise WarpError(f"{where}: display.fov_deg", "must be a table {left, right, up, down} of degrees") from None
    direction = s.get("direction", "top-to-bottom")
    eyes = s.get("eyes", "simultaneous")
    if eyes not in ("simultaneous", "sequential"):
        raise WarpError(f"{where}: scanout.eyes", f"must be simultaneous or sequential, got {eyes!r}")
    try:
        spec = DisplaySpec(int(width), int(height), fov, str(direction), refresh, str(table.get("name", path.stem)))
    except WarpError as err:
        raise WarpError(f"{where}: scanout.direction", err.what) from None
    hz = Fraction(refresh).limit_denominator(1_000_000)
    period = 1e9 / float(hz)
    vblank = int(round(_num(table, "scanout.vblank_ms", where, 0.0) * 1e6))
    if vblank >= period:
        raise WarpError(f"{where}: scanout.vblank_ms", f"must be shorter than the frame period ({period / 1e6:.3f} ms)")
    persistence = d.get("persistence", "full")
    if persistence not in ("full", "low"):
        raise WarpError(f"{where}: display.persistence", f"must be full or low, got {persistence!r}")
    delay = photon_delay_ns(int(round(_num(table, "display.processing_ms", where, 0.0) * 1e6)),
                            _num(table, "display.buffered_frames", where, 0, maximum=16), period,
                            int(round(_num(table, "display.switching_ms", where, 0.0) * 1e6)),
                            int(round(_num(table, "display.illumination_ms", where, 2.0) * 1e6)) if persistence == "low" else None)
    vertical = spec.scan_direction in ("top-to-bottom", "bottom-to-top")
    n = spec.height_px if vertical else spec.width_px
    lines = 2 * n if eyes == "sequential" else n
    return VirtualDisplay(spec, DisplayTiming(lines, vblank, delay), eyes, hz, spec.name, str(path))
