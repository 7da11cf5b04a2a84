"""Headset files (``configs/headsets/*.toml``): the one validated loader, used by latency/ (the
pipeline model) and warp/ (the compositor's display) alike.

A headset file holds ``name`` and three tables: ``display`` (the panel: refresh rate,
resolution, field of view, processing and pixel timing), ``scanout`` (scan direction, eyes,
vertical blank) and ``sensor`` (the head tracker's sampling and delays). Every key is checked
against :data:`HEADSET_SCHEMA` with :func:`configs.schema.check_value`; unknown tables and
keys, wrong types (``width_px = 1.9``), out-of-range values and a field of view out of order
are one-line :class:`configs.ConfigError` s naming the file and key.

Duration distributions (``sensor.os_delay_ms``) are latency's to parse: :func:`load_headset`
takes its parser. Without one (warp/, which does not use the sensor) a number is bounded and
worded exactly as latency's parser does, and a table must name a known ``dist``; only the
parameters inside a table are left to latency.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from configs import ConfigError, load
from configs.schema import DistParser, Key, check_value, flatten, parse_override

__all__ = ["HEADSET_SECTIONS", "HEADSET_SCHEMA", "SCAN_DIRECTIONS", "Headset", "load_headset", "sample_period_ns"]


def sample_period_ns(rate_hz: float | None) -> int | None:
    """The period (int ns, at least 1) of a headset's ``sensor.rate_hz`` or
    ``sensor.transport_poll_hz``: 1e9 / rate rounded; None for None (an ideal sensor, no polling).
    The model's sensor and the closed loop's velocity estimate both use it."""
    return None if rate_hz is None else max(1, int(round(1e9 / rate_hz)))

SCAN_DIRECTIONS = ("top-to-bottom", "bottom-to-top", "left-to-right", "right-to-left")
HEADSET_SECTIONS = ("sensor", "scanout", "display")

_K = Key
#: Every key a headset file may hold (a pipeline file may hold them too), in documentation order.
HEADSET_SCHEMA: dict[str, Key] = {
    "sensor.rate_hz": _K("rate", "ideal", "Hz", "Sensor sample rate, or `\"ideal\"`: sampled exactly when read (the article's diagrams).", choices=("ideal",)),
    "sensor.jitter_ms": _K("float", 0.0, "ms", "Standard deviation of each sample interval: the sensor's clock is not locked to the display's, so the sample phase wanders.", minimum=0),
    "sensor.filter_delay_ms": _K("float", 0.0, "ms", "Internal filter delay: a sample describes the motion this long before it is ready.", minimum=0),
    "sensor.transport_poll_hz": _K("rate", "none", "Hz", "USB HID polling rate (125 Hz: up to 8 ms of sample age; 1000 Hz: up to 1 ms), or `\"none\"` (delivered at once).", choices=("none",)),
    "sensor.os_delay_ms": _K("dist", 0.0, "ms", "Delay from a report's arrival to the application seeing it, drawn per read (for example uniform 0 to 2 ms)."),
    "sensor.noise_deg": _K("float", 0.0, "degrees", "Closed loop (`vr-latency registration`): orientation noise of each sensor sample, standard deviation per axis; a value not from a datasheet should say \"assumed\" in a comment.", minimum=0, maximum=90, why="noise beyond a quarter turn is no head tracker"),
    # display (warp/ reads refresh_hz, width_px, height_px, fov_deg)
    "display.refresh_hz": _K("float", 60.0, "Hz", "Refresh rate; sets the frame period.", positive=True),
    "display.width_px": _K("int", 1920, "px", "Width of one eye's image.", minimum=1, maximum=16_384, why="the largest GL framebuffer warp/ allows"),
    "display.height_px": _K("int", 1080, "px", "Height of one eye's image.", minimum=1, maximum=16_384, why="the largest GL framebuffer warp/ allows"),
    "display.fov_deg": _K("fov", None, "degrees", "Per-eye field of view `{left, right, up, down}` (left and down negative); used by warp/, checked here.", optional=True),
    "display.processing_ms": _K("float", 0.0, "ms", "Display processing delay before pixels change.", minimum=0),
    "display.buffered_frames": _K("int", 0, "frames", "Whole frames the display buffers internally (each adds one frame period).", minimum=0, maximum=16, why="no driver or display queues more"),
    "display.switching_ms": _K("float", 0.0, "ms", "Pixel switching time; the photon time is when the transition is half done.", minimum=0),
    "display.persistence": _K("str", "full", "-", "`full`, or `low`: pixels lit for an illumination window, latency measured to its middle.", choices=("full", "low")),
    "display.illumination_ms": _K("float", 2.0, "ms", "Low persistence: how long each line is lit.", positive=True),
    # scanout (warp/ reads direction)
    "scanout.direction": _K("str", "top-to-bottom", "-", "Scan direction of the panel.", choices=SCAN_DIRECTIONS),
    "scanout.eyes": _K("str", "simultaneous", "-", "`simultaneous`: both eyes' lines go out together; `sequential`: one eye's lines after the other's.", choices=("simultaneous", "sequential")),
    "scanout.vblank_ms": _K("float", 0.0, "ms", "Vertical blank after each vsync, before active scanout; active scanout lasts the rest of the period.", minimum=0),
}


@dataclass(frozen=True)
class Headset:
    """A checked headset file: ``path``, ``label`` (its ``name``, else the file name), and
    ``values``: every key the file gives, flat (``"display.width_px"``), typed and checked."""

    path: Path
    label: str
    values: dict[str, Any] = field(default_factory=dict)

    def get(self, key: str) -> Any:
        """The file's value of ``key``, or the schema default when the file leaves it out."""
        if key not in HEADSET_SCHEMA:
            raise KeyError(key)
        return self.values.get(key, HEADSET_SCHEMA[key].default)

    def require(self, *keys: str, why: str) -> None:
        """ConfigError naming the file when any of ``keys`` is missing (``why``: who needs it)."""
        missing = [k for k in keys if k not in self.values]
        if missing:
            raise ConfigError(f"{self.path}: {missing[0]}", f"missing; {why} needs {', '.join(keys)}")


def load_headset(name: str, parse_dist: DistParser | None = None, sets: Sequence[str] = ()) -> Headset:
    """Find, parse and check the headset ``name`` (a shipped name like ``"dk2"`` or a file), then
    apply ``sets``: ``--set key.path=value`` overrides of headset keys (``warpd serve``'s), each
    checked like a file value (errors at ``--set: key``). The later source wins."""
    path, table = load("headsets", name)
    where = str(path)
    flat = flatten(table, where, HEADSET_SECTIONS, ("name",), HEADSET_SCHEMA)
    label = flat.pop("name", path.stem)
    if not isinstance(label, str):
        raise ConfigError(f"{where}: name", f"must be a string, got {label!r}")
    values = {k: check_value(k, HEADSET_SCHEMA[k], v, where, path.parent, parse_dist) for k, v in flat.items()}
    for item in sets:
        key, value = parse_override(item, HEADSET_SCHEMA)
        values[key] = check_value(key, HEADSET_SCHEMA[key], value, "--set", Path.cwd(), parse_dist)
    return Headset(path, label or path.stem, values)
