"""One factory for every source a command line can name.

``dk1`` / ``dk2``: an Oculus Rift DK1 / DK2 over HID (devices.rift).
``serial:URL?framing=teapot|hatire``: a serial IMU at any pyserial URL (devices.serial_imu);
other query parameters stay part of the pyserial URL.
anything else: a trace file, replayed (paced, or ``fast``; optionally looping).

Drivers are imported only when named, so trace replay works without them.
"""

from __future__ import annotations

import os
import re
from urllib.parse import parse_qsl, urlencode

from devices.errors import DeviceError
from devices.readers import load_trace
from devices.replay import ReplaySource
from devices.source import SampleSource

__all__ = ["open_source", "parse_serial_spec", "SourceSpecError"]

FRAMINGS = ("teapot", "hatire")


class SourceSpecError(DeviceError):
    """A source name that is not dk1, dk2, serial:URL?framing=... or a readable trace."""


def parse_serial_spec(spec: str) -> tuple[str, str]:
    """``serial:URL?framing=F`` → (pyserial URL without the framing parameter, F)."""
    body = spec[len("serial:"):]
    base, sep, query = body.partition("?")
    params = parse_qsl(query, keep_blank_values=True) if sep else []
    framing = [v for k, v in params if k == "framing"]
    rest = [(k, v) for k, v in params if k != "framing"]
    if not base:
        raise SourceSpecError(spec, "no serial URL after 'serial:' (e.g. serial:/dev/ttyUSB0?framing=teapot)")
    if len(framing) != 1 or framing[0] not in FRAMINGS:
        raise SourceSpecError(spec, f"add ?framing= one of {', '.join(FRAMINGS)}")
    url = base + ("?" + urlencode(rest) if rest else "")
    return url, framing[0]


def open_source(spec: str, *, speed: float = 1.0, fast: bool = False, loop: bool = False,
                format: str | None = None, repair_time: bool = False) -> SampleSource:
    """Open the source a spec names (see the module docstring)."""
    if spec in ("dk1", "dk2"):
        from devices import rift  # noqa: PLC0415 - driver loaded on demand

        return rift.open_tracker(spec)
    if spec.startswith("serial:"):
        url, framing = parse_serial_spec(spec)
        from devices import serial_imu  # noqa: PLC0415

        return serial_imu.open_serial_source(url, framing)
    kind = re.match(r"([A-Za-z][A-Za-z0-9+-]*):", spec)
    if kind and not os.path.exists(spec):          # "bogus:thing" names a kind of tracker, not a file
        raise SourceSpecError(spec, f"unknown tracker kind {kind[1]!r}: a source is dk1, dk2, "
                                    "serial:URL?framing=teapot|hatire, or a trace file")
    trace = load_trace(spec, format=format, repair_time=repair_time)
    return ReplaySource(trace, speed=speed, fast=fast, loop=loop)
