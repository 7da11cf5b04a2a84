"""Oculus Rift DK1 and DK2 HID reports: decoding input reports, encoding and decoding the
feature reports the driver uses. Pure functions of bytes: no device, no clock, no threads.

Byte layouts (little-endian; sources: the m2p issue, cross-checked against OpenHMD
``src/drv_oculus_rift/packet.c`` and LibOVR 0.2 ``OVR_SensorImpl.cpp``; see docs/drivers.md):

- DK1 input report, id 1, 62 bytes (64 accepted): 1 sample count, 2-3 timestamp u16 ms,
  4-5 last command id, 6-7 temperature s16 0.01 °C, three 16-byte sample slots at 8 + 16·i
  (accelerometer then gyro, each three packed 21-bit values, see :mod:`devices.bitfields`),
  56-61 magnetometer x, y, z s16. Only min(count, 3) slots hold data.
- DK2 input report, id 11, 64 bytes: 1-2 last command id, 3 sample count (2 slots),
  4-5 running sample count u16, 6-7 temperature s16 0.01 °C, 8-11 timestamp u32 µs, two slots
  at 12 + 16·i, magnetometer at 44-49.
- Scales: 1e-4 m/s², 1e-4 rad/s, magnetometer 1e-4 gauss.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

from devices.bitfields import unpack_triple
from devices.errors import DeviceError
from devices.samples import Vec3

__all__ = [
    "VENDOR_ID", "PRODUCT_IDS", "INPUT_REPORT_IDS", "KEEP_ALIVE_IDS", "FEATURE_SENSOR_CONFIG",
    "FEATURE_RANGE", "Model", "ReportError", "RiftSample", "RiftReport",
    "parse_dk1_report", "parse_dk2_report", "parse_report",
    "SensorConfig", "SensorRange", "decode_sensor_config", "encode_sensor_config",
    "decode_sensor_range", "encode_keep_alive", "SLOTS", "SAMPLE_PERIOD_NS", "GAUSS_TO_UT",
    "CONFIG_RAW_MODE", "CONFIG_USE_CALIBRATION", "CONFIG_AUTO_CALIBRATION", "CONFIG_SENSOR_COORDINATES",
]

Model = Literal["dk1", "dk2"]

VENDOR_ID = 0x2833
"""Oculus VR, Inc."""
PRODUCT_IDS: dict[str, int] = {"dk1": 0x0001, "dk2": 0x0021}

INPUT_REPORT_IDS: dict[str, int] = {"dk1": 1, "dk2": 11}
FEATURE_SENSOR_CONFIG = 2
FEATURE_RANGE = 4
KEEP_ALIVE_IDS: dict[str, int] = {"dk1": 8, "dk2": 17}

ACCEL_SCALE = 1e-4   # m/s² per count
GYRO_SCALE = 1e-4    # rad/s per count
MAG_SCALE = 1e-4     # gauss per count
TEMPERATURE_SCALE = 0.01  # °C per count
GAUSS_TO_UT = 100.0  # IMUSample.mag is in microtesla

SLOTS: dict[str, int] = {"dk1": 3, "dk2": 2}
SAMPLE_PERIOD_NS = 1_000_000
"""Both trackers sample at 1 kHz: consecutive samples of one report are 1 ms apart."""

# Sensor-config flag bits (OpenHMD rift.h, LibOVR SensorConfigImpl).
CONFIG_RAW_MODE = 0x01
CONFIG_USE_CALIBRATION = 0x04
CONFIG_AUTO_CALIBRATION = 0x08
CONFIG_SENSOR_COORDINATES = 0x40
"""Set: the firmware reports in the sensor chip's frame; clear: in the HMD frame (+X right,
+Y up, +Z back toward the wearer), which is OpenXR's head frame. The driver clears it."""


class ReportError(DeviceError):
    """A HID report that is not a tracker report of the expected kind (id or length)."""

@dataclass(frozen=True, slots=True)
class RiftSample:
    """One IMU sample slot of a report: accel in m/s², gyro in rad/s, tracker axes."""

    accel: Vec3
    gyro: Vec3


@dataclass(frozen=True, slots=True)
class RiftReport:
    """A decoded tracker input report, values scaled, counters raw.

    samples: the min(sample_count, slots) filled slots, oldest first. mag: gauss, as sent
    (x, y, z fields). timestamp: raw device counter (DK1 u16 ms, DK2 u32 µs) of the newest
    sample. sample_count: raw count field. lost_samples: how many samples the device
    counted but could not fit in the report (sample_count - slots when positive).
    running_sample_count: DK2's u16 sample counter, None for DK1.
    """

    model: str
    samples: tuple[RiftSample, ...]
    mag: Vec3
    timestamp: int
    sample_count: int
    temperature_c: float
    last_command_id: int
    lost_samples: int
    running_sample_count: int | None = None


@dataclass(frozen=True, slots=True)
class _Layout:
    """Where a model's input report keeps its fields (byte offsets from the report id)."""

    lengths: tuple[int, ...]
    head: struct.Struct          # the fields from byte 0, in report order
    fields: tuple[str, ...]      # their names: id, count, timestamp, command, temperature[, running]
    first_slot: int
    mag_at: int


_LAYOUTS: dict[str, _Layout] = {
    "dk1": _Layout((62, 64), struct.Struct("<BBHHh"), ("id", "count", "timestamp", "command", "temperature"), 8, 56),
    "dk2": _Layout((64,), struct.Struct("<BHBHhI"), ("id", "command", "count", "running", "temperature", "timestamp"), 12, 44),
}
_MAG = struct.Struct("<hhh")


def _as_bytes(data: Any, where: str) -> bytes:
    if isinstance(data, bytes):
        return data
    try:
        return bytes(data)
    except (TypeError, ValueError) as exc:
        raise ReportError(where, f"not a byte string ({type(data).__name__})") from exc


def _slot(data: bytes, offset: int) -> RiftSample:
    ax, ay, az = unpack_triple(data, offset)
    gx, gy, gz = unpack_triple(data, offset + 8)
    return RiftSample(
        accel=(ax * ACCEL_SCALE, ay * ACCEL_SCALE, az * ACCEL_SCALE),
        gyro=(gx * GYRO_SCALE, gy * GYRO_SCALE, gz * GYRO_SCALE),
    )


def _check(data: bytes, model: str, lengths: tuple[int, ...]) -> None:
    where = f"rift {model} report"
    if len(data) not in lengths:
        expected = " or ".join(str(n) for n in lengths)
        raise ReportError(where, f"length {len(data)} bytes, expected {expected}")
    if data[0] != INPUT_REPORT_IDS[model]:
        raise ReportError(where, f"report id {data[0]}, expected {INPUT_REPORT_IDS[model]}")


def _parse(model: str, data: Any) -> RiftReport:
    layout = _LAYOUTS[model]
    data = _as_bytes(data, f"rift {model} report")
    _check(data, model, layout.lengths)
    head = dict(zip(layout.fields, layout.head.unpack_from(data, 0)))
    count = head["count"]
    filled = min(count, SLOTS[model])
    mx, my, mz = _MAG.unpack_from(data, layout.mag_at)
    return RiftReport(
        model=model,
        samples=tuple(_slot(data, layout.first_slot + 16 * i) for i in range(filled)),
        mag=(mx * MAG_SCALE, my * MAG_SCALE, mz * MAG_SCALE),
        timestamp=head["timestamp"],
        sample_count=count,
        temperature_c=head["temperature"] * TEMPERATURE_SCALE,
        last_command_id=head["command"],
        lost_samples=count - filled,
        running_sample_count=head.get("running"),
    )


def parse_dk1_report(data: bytes) -> RiftReport:
    """Decode a DK1 tracker report (id 1, 62 or 64 bytes); raises :class:`ReportError`."""
    return _parse("dk1", data)


def parse_dk2_report(data: bytes) -> RiftReport:
    """Decode a DK2 tracker report (id 11, 64 bytes); raises :class:`ReportError`."""
    return _parse("dk2", data)


def parse_report(model: str, data: bytes) -> RiftReport:
    """Decode a report of ``model`` ("dk1" or "dk2")."""
    if model not in _LAYOUTS:
        raise ReportError("rift", f"unknown model {model!r}, expected dk1 or dk2")
    return _parse(model, data)


# ---------------------------------------------------------------------------- feature reports

@dataclass(frozen=True, slots=True)
class SensorConfig:
    """Feature report 2: flags (CONFIG_* bits), packet interval, and the bytes after them
    (keep-alive interval on DK1), kept verbatim so a read-modify-write preserves them."""

    command_id: int
    flags: int
    packet_interval: int
    tail: bytes = b""


@dataclass(frozen=True, slots=True)
class SensorRange:
    """Feature report 4: accelerometer range in g, gyro range in deg/s, magnetometer range
    in milligauss, as the firmware reports them."""

    accel_g: int
    gyro_dps: int
    mag_mgauss: int


def decode_sensor_config(data: Sequence[int] | bytes) -> SensorConfig:
    """Decode feature report 2 (at least 5 bytes, id first); raises :class:`ReportError`."""
    raw = _as_bytes(data, "rift sensor config")
    if len(raw) < 5 or raw[0] != FEATURE_SENSOR_CONFIG:
        raise ReportError("rift sensor config", f"unexpected feature report {raw[:8].hex()}")
    command, flags, interval = struct.unpack_from("<HBB", raw, 1)
    return SensorConfig(command, flags, interval, raw[5:])


def encode_sensor_config(config: SensorConfig) -> bytes:
    """Feature report 2 bytes for ``config``."""
    return struct.pack("<BHBB", FEATURE_SENSOR_CONFIG, config.command_id, config.flags,
                       config.packet_interval) + config.tail


def decode_sensor_range(data: Sequence[int] | bytes) -> SensorRange:
    """Decode feature report 4 (id, command id u16, accel u8, gyro u16, mag u16)."""
    raw = _as_bytes(data, "rift sensor range")
    if len(raw) < 8 or raw[0] != FEATURE_RANGE:
        raise ReportError("rift sensor range", f"unexpected feature report {raw[:8].hex()}")
    _, accel, gyro, mag = struct.unpack_from("<HBHH", raw, 1)
    return SensorRange(accel, gyro, mag)


def encode_keep_alive(model: str, interval_ms: int, command_id: int = 0) -> bytes:
    """The keep-alive feature report: the tracker streams for ``interval_ms`` after it.

    DK1: id 8, command id u16, interval u16 (5 bytes). DK2: id 17, command id u16, the input
    report to keep streaming (11) u8, interval u16 (6 bytes).
    """
    if not 0 < interval_ms <= 0xFFFF:
        raise ValueError(f"keep-alive interval {interval_ms} ms is outside 1..65535")
    if model == "dk1":
        return struct.pack("<BHH", KEEP_ALIVE_IDS["dk1"], command_id, interval_ms)
    if model == "dk2":
        return struct.pack("<BHBH", KEEP_ALIVE_IDS["dk2"], command_id, INPUT_REPORT_IDS["dk2"],
                           interval_ms)
    raise ValueError(f"unknown model {model!r}")
