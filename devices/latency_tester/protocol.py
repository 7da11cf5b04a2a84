"""The Oculus Latency Tester's USB HID reports (VID 0x2833, PID 0x0101), pure bytes.

Layouts are those of the device's open firmware (github.com/facebookarchive/LatencyTester,
``Firmware/feature_reports.c``, ``sample_packet.c``, ``trigger_packet.c``, ``usb/src/usb_desc.c``)
and of LibOVR 0.2's host side (``LibOVR/Src/OVR_LatencyTestImpl.cpp``), which agree: every
report starts with its id, multi-byte fields are little-endian (the firmware is a Cortex-M3
writing ``uint16_t`` in place; LibOVR decodes them low byte first), colours are R, G, B bytes,
and the firmware's timestamps are its 1 ms SysTick count (``tick.c``), 16 bits, wrapping.

Feature reports (host to device), total length with the id byte:

* 5 configuration, 5 bytes: id, send_samples (bit 0), threshold R, G, B;
* 6 DFU, 4 bytes: id, command id u16, use_dfu: restarts the device into its boot loader.
  m2p never sends it (no encoder here);
* 7 calibrate, 4 bytes: id, R, G, B: the colour now shown (0 sets the black level of a
  channel, 255 its white level, from the sensor's running average);
* 8 start test, 6 bytes: id, command id u16, target R, G, B;
* 9 display, 6 bytes: id, mode (0 auto, 1 a number, 2 raw segments), value u32.

Input reports (device to host):

* 1 samples, 64 bytes: id, count (<= 20), timestamp u16 of the first sample, then count
  R, G, B triples (one per 1 ms tick; streamed only when configuration asked);
* 2 colour detected, 13 bytes: id, command id u16, timestamp u16, elapsed u16 (ms from the
  start-test report's arrival to the tick whose sample matched, saturating at 65535),
  detected R, G, B, target R, G, B;
* 3 test started, 8 bytes: id, command id u16, timestamp u16, target R, G, B;
* 4 button, 5 bytes: id, press count u16, timestamp u16.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from devices.errors import DeviceError

__all__ = [
    "VENDOR_ID", "PRODUCT_ID", "FEATURE_CONFIG", "FEATURE_DFU", "FEATURE_CALIBRATE", "FEATURE_START_TEST",
    "FEATURE_DISPLAY", "FEATURE_SIZES", "INPUT_SAMPLES", "INPUT_COLOR_DETECTED", "INPUT_TEST_STARTED",
    "INPUT_BUTTON", "INPUT_SIZES", "MAX_SAMPLES", "RGB", "ReportError", "Configuration", "Calibrate",
    "StartTest", "DisplayReport", "Samples", "ColorDetected", "TestStarted", "Button", "InputReport",
    "encode_configuration", "encode_calibrate", "encode_start_test", "encode_display", "decode_feature",
    "decode_input",
]

VENDOR_ID = 0x2833
PRODUCT_ID = 0x0101

FEATURE_CONFIG, FEATURE_DFU, FEATURE_CALIBRATE, FEATURE_START_TEST, FEATURE_DISPLAY = 5, 6, 7, 8, 9
FEATURE_SIZES = {FEATURE_CONFIG: 5, FEATURE_DFU: 4, FEATURE_CALIBRATE: 4, FEATURE_START_TEST: 6, FEATURE_DISPLAY: 6}
"""Feature report lengths in bytes, id included (the firmware's ``feature_report_size``)."""

INPUT_SAMPLES, INPUT_COLOR_DETECTED, INPUT_TEST_STARTED, INPUT_BUTTON = 1, 2, 3, 4
INPUT_SIZES = {INPUT_SAMPLES: 64, INPUT_COLOR_DETECTED: 13, INPUT_TEST_STARTED: 8, INPUT_BUTTON: 5}
"""Input report lengths in bytes, id included (the firmware's ``report_size``, SAMPLE_PACKET_SIZE)."""

MAX_SAMPLES = 20

RGB = tuple[int, int, int]


class ReportError(DeviceError):
    """A report that is not one of the tester's: unknown id, too short, a field out of range."""


def _rgb(value, what: str) -> RGB:
    try:
        r, g, b = (int(v) for v in value)
    except (TypeError, ValueError):
        raise ReportError("latency tester", f"{what} must be three integers R, G, B, got {value!r}") from None
    for v in (r, g, b):
        if not 0 <= v <= 255:
            raise ReportError("latency tester", f"{what} components must be 0..255, got {value!r}")
    return (r, g, b)


def _u16(value: int, what: str) -> int:
    if not 0 <= int(value) <= 0xFFFF:
        raise ReportError("latency tester", f"{what} must fit 16 bits, got {value}")
    return int(value)


@dataclass(frozen=True)
class Configuration:
    """Feature report 5: stream samples (input report 1) or not; the per-channel match threshold
    (a sample matches the target when every channel is within it)."""

    send_samples: bool
    threshold: RGB


@dataclass(frozen=True)
class Calibrate:
    """Feature report 7: the colour the display shows now (0 or 255 per channel)."""

    color: RGB


@dataclass(frozen=True)
class StartTest:
    """Feature report 8: wait for ``target``; the answer carries ``command_id``."""

    command_id: int
    target: RGB


@dataclass(frozen=True)
class DisplayReport:
    """Feature report 9: the tester's 7-segment display: mode 0 auto (the firmware shows the
    elapsed ms), 1 the number ``value``, 2 ``value`` as raw segment bits (4 digits, a byte each)."""

    mode: int
    value: int


@dataclass(frozen=True)
class Samples:
    """Input report 1: ``samples`` (R, G, B after calibration), one per ms from ``timestamp_ms``."""

    timestamp_ms: int
    samples: tuple[RGB, ...]


@dataclass(frozen=True)
class ColorDetected:
    """Input report 2: the sensor matched ``target`` ``elapsed_ms`` after the start-test report
    arrived (device ticks, whole ms); ``detected`` is the matching sample."""

    command_id: int
    timestamp_ms: int
    elapsed_ms: int
    detected: RGB
    target: RGB


@dataclass(frozen=True)
class TestStarted:
    """Input report 3: the device took the start-test report and now waits for ``target``."""

    command_id: int
    timestamp_ms: int
    target: RGB


@dataclass(frozen=True)
class Button:
    """Input report 4: the button was pressed (``count`` presses since power-up)."""

    count: int
    timestamp_ms: int


InputReport = Samples | ColorDetected | TestStarted | Button


def encode_configuration(c: Configuration) -> bytes:
    return bytes([FEATURE_CONFIG, 1 if c.send_samples else 0, *_rgb(c.threshold, "threshold")])


def encode_calibrate(c: Calibrate) -> bytes:
    return bytes([FEATURE_CALIBRATE, *_rgb(c.color, "calibration colour")])


def encode_start_test(s: StartTest) -> bytes:
    return struct.pack("<BH", FEATURE_START_TEST, _u16(s.command_id, "command id")) + bytes(_rgb(s.target, "target"))


def encode_display(d: DisplayReport) -> bytes:
    if not 0 <= d.mode <= 255 or not 0 <= d.value <= 0xFFFFFFFF:
        raise ReportError("latency tester", f"display mode must be a byte and value 32 bits, got {d.mode}, {d.value}")
    return struct.pack("<BBI", FEATURE_DISPLAY, d.mode, d.value)


def _check_length(data: bytes, sizes: dict[int, int], kind: str) -> int:
    if not data:
        raise ReportError("latency tester", f"empty {kind} report")
    rid = data[0]
    if rid not in sizes:
        raise ReportError("latency tester", f"unknown {kind} report id {rid} ({len(data)} bytes)")
    if len(data) < sizes[rid]:
        raise ReportError("latency tester", f"{kind} report {rid} is {len(data)} bytes, expected {sizes[rid]}")
    return rid


def decode_feature(data: bytes) -> Configuration | Calibrate | StartTest | DisplayReport:
    """A feature report's fields (what ``get_feature_report`` returns); DFU is refused."""
    data = bytes(data)
    rid = _check_length(data, FEATURE_SIZES, "feature")
    if rid == FEATURE_CONFIG:
        return Configuration(bool(data[1] & 1), (data[2], data[3], data[4]))
    if rid == FEATURE_CALIBRATE:
        return Calibrate((data[1], data[2], data[3]))
    if rid == FEATURE_START_TEST:
        (cid,) = struct.unpack_from("<H", data, 1)
        return StartTest(cid, (data[3], data[4], data[5]))
    if rid == FEATURE_DISPLAY:
        mode, value = struct.unpack_from("<BI", data, 1)
        return DisplayReport(mode, value)
    raise ReportError("latency tester", "feature report 6 (DFU) is not decoded: m2p never uses it")


def decode_input(data: bytes) -> InputReport:
    """One input report (as hidapi's ``read`` returns it, id first); raises :class:`ReportError`
    for anything else. Longer reports are accepted (the extra bytes are padding)."""
    data = bytes(data)
    rid = _check_length(data, INPUT_SIZES, "input")
    if rid == INPUT_SAMPLES:
        count = data[1]
        if count > MAX_SAMPLES:
            raise ReportError("latency tester", f"samples report counts {count} samples, at most {MAX_SAMPLES} fit")
        (ts,) = struct.unpack_from("<H", data, 2)
        return Samples(ts, tuple((data[4 + 3 * i], data[5 + 3 * i], data[6 + 3 * i]) for i in range(count)))
    if rid == INPUT_COLOR_DETECTED:
        cid, ts, elapsed = struct.unpack_from("<HHH", data, 1)
        return ColorDetected(cid, ts, elapsed, (data[7], data[8], data[9]), (data[10], data[11], data[12]))
    if rid == INPUT_TEST_STARTED:
        cid, ts = struct.unpack_from("<HH", data, 1)
        return TestStarted(cid, ts, (data[5], data[6], data[7]))
    count, ts = struct.unpack_from("<HH", data, 1)
    return Button(count, ts)
