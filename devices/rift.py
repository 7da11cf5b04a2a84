"""Oculus Rift DK1 and DK2 head trackers over USB HID (hidapi): report parsing and the driver.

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

The driver (:func:`open_tracker`) runs one thread that owns the HID device: it reads reports
with a timeout, sends the keep-alive feature report, turns reports into
:class:`~devices.samples.IMUSample` objects timed by the device's own counter, and re-opens
the device after it was unplugged.
"""

from __future__ import annotations

import queue
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from devices.bitfields import unpack_triple
from devices.errors import DeviceError
from devices.samples import IMUSample, Vec3
from devices.source import DeviceEvent, EventCallback, SourceBase

__all__ = [
    "VENDOR_ID", "PRODUCT_IDS", "Model", "ReportError", "TrackerNotFound",
    "RiftSample", "RiftReport", "parse_dk1_report", "parse_dk2_report", "parse_report",
    "SensorConfig", "SensorRange", "decode_sensor_config", "encode_sensor_config",
    "decode_sensor_range", "encode_keep_alive", "enumerate_trackers",
    "LatencyStats", "ReportAssembler", "RiftTracker", "open_tracker",
    "CONFIG_USE_CALIBRATION", "CONFIG_AUTO_CALIBRATION", "CONFIG_SENSOR_COORDINATES",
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


class TrackerNotFound(DeviceError):
    """No Rift of the requested model could be opened."""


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


def enumerate_trackers() -> list[dict]:
    """The Rift trackers hidapi can see: one dict per HID interface with ``model``, ``path``
    (str, accepted by :func:`open_tracker`), ``vendor_id``, ``product_id``, ``serial_number``,
    ``product_string``, ``interface_number``."""
    import hid  # hidapi: imported here so parsing works without the native library

    found: list[dict] = []
    for model, pid in PRODUCT_IDS.items():
        for info in hid.enumerate(VENDOR_ID, pid):
            path = info.get("path")
            found.append({
                "model": model,
                "path": path.decode(errors="replace") if isinstance(path, bytes) else path,
                "vendor_id": info.get("vendor_id", VENDOR_ID),
                "product_id": info.get("product_id", pid),
                "serial_number": info.get("serial_number") or "",
                "product_string": info.get("product_string") or "",
                "interface_number": info.get("interface_number", -1),
            })
    return found


# ---------------------------------------------------------------------------- timing

@dataclass(frozen=True, slots=True)
class LatencyStats:
    """Host arrival minus sample time of each report's newest sample, ns.

    The device and host clocks share no epoch, so the anchor is the fastest report of the
    first ``anchor_reports``: these figures are the transport delay *beyond* that fastest
    report (its jitter and queueing), plus clock drift over long runs. count is the number of
    reports in the window.
    """

    count: int
    min_ns: int
    p50_ns: int
    p99_ns: int
    max_ns: int
    mean_ns: float


class ReportAssembler:
    """Turns raw reports and their host arrival times into timed IMU samples (no I/O).

    Sample time = anchor + device time, where the device counter is unwrapped (16-bit ms on
    DK1, 32-bit µs on DK2) and the anchor (host minus device clock) is the minimum over the
    first ``anchor_reports`` reports, whose samples are held back until it is known. A report's
    timestamp belongs to its newest sample; earlier slots are 1 ms apart before it (LibOVR's
    reading). Emitted t_ns values increase strictly.

    ``feed`` returns the samples that became ready plus the number of samples lost
    (in-report overflow and timestamp gaps), and raises :class:`ReportError` for bad reports.
    """

    def __init__(self, model: str, anchor_reports: int = 32, latency_window: int = 4096,
                 resync_ns: int = 500_000_000) -> None:
        if model not in PRODUCT_IDS:
            raise ValueError(f"unknown model {model!r}")
        self.model = model
        self._parse = parse_dk1_report if model == "dk1" else parse_dk2_report
        self._wrap = 1 << (16 if model == "dk1" else 32)
        self._tick_ns = 1_000_000 if model == "dk1" else 1_000
        self._anchor_reports = max(1, anchor_reports)
        self._resync_ns = resync_ns
        self._latency: deque[int] = deque(maxlen=latency_window)
        self.mag_swap = model == "dk1"
        self._last_t = -(1 << 62)
        self.reset()

    def reset(self) -> None:
        """Forget the device clock (after a re-plug the counter restarts)."""
        self._last_raw: int | None = None
        self._last_host = 0
        self._device_ns = 0
        self._anchor: int | None = None
        self._pending: list[tuple[RiftReport, int, int]] = []
        self.last_report: RiftReport | None = None

    def latency_stats(self) -> LatencyStats | None:
        """Statistics of the recent host-arrival offsets, or None before the anchor is set."""
        snapshot = self._latency.copy()  # atomic: the driver thread keeps appending
        if not snapshot:
            return None
        arr = np.array(snapshot, dtype=np.int64)
        p50, p99 = np.percentile(arr, [50, 99])
        return LatencyStats(len(arr), int(arr.min()), int(p50), int(p99), int(arr.max()),
                            float(arr.mean()))

    def feed(self, data: bytes, host_ns: int) -> tuple[list[IMUSample], int]:
        report = self._parse(data)
        self.last_report = report
        lost = report.lost_samples
        if self._last_raw is None:
            self._device_ns = 0
        else:
            delta_ticks = (report.timestamp - self._last_raw) % self._wrap
            delta_ns = delta_ticks * self._tick_ns
            host_delta = host_ns - self._last_host
            # A 16-bit ms counter wraps every 65.5 s: add the wraps the host clock says passed.
            wrap_ns = self._wrap * self._tick_ns
            if host_delta > delta_ns + wrap_ns // 2:
                delta_ns += ((host_delta - delta_ns + wrap_ns // 2) // wrap_ns) * wrap_ns
            if delta_ns - host_delta > self._resync_ns and self._anchor is not None:
                # The device clock ran far ahead of the host's: the counter restarted (a
                # firmware reset looks like a jump forward modulo the wrap). Re-anchor.
                # (A host stall is the other way round and keeps the anchor.)
                self._anchor = None
                self._device_ns = 0
            else:
                self._device_ns += delta_ns
                gap = round(delta_ns / SAMPLE_PERIOD_NS) - report.sample_count
                if gap > 0:
                    lost += gap
        self._last_raw = report.timestamp
        self._last_host = host_ns
        if self._anchor is None:
            self._pending.append((report, self._device_ns, host_ns))
            if len(self._pending) < self._anchor_reports:
                return [], lost
            self._anchor = min(h - d for _, d, h in self._pending)
            pending, self._pending = self._pending, []
            out: list[IMUSample] = []
            for rep, dev, host in pending:
                out.extend(self._samples(rep, dev, host))
            return out, lost
        return self._samples(report, self._device_ns, host_ns), lost

    def _samples(self, report: RiftReport, device_ns: int, host_ns: int) -> list[IMUSample]:
        newest = self._anchor + device_ns
        self._latency.append(host_ns - newest)
        mx, my, mz = report.mag
        # DK1 firmware swaps the magnetometer's y and z in the HMD frame (LibOVR 0.2).
        mag = ((mx * GAUSS_TO_UT, mz * GAUSS_TO_UT, my * GAUSS_TO_UT) if self.mag_swap
               else (mx * GAUSS_TO_UT, my * GAUSS_TO_UT, mz * GAUSS_TO_UT))
        n = len(report.samples)
        out = []
        last = self._last_t
        for i, s in enumerate(report.samples):
            t = newest - (n - 1 - i) * SAMPLE_PERIOD_NS
            if t <= last:
                t = last + 1
            last = t
            out.append(IMUSample(t_ns=t, gyro=s.gyro, accel=s.accel, mag=mag,
                                 temperature_c=report.temperature_c, host_ns=host_ns))
        self._last_t = last
        return out


# ---------------------------------------------------------------------------- the driver

DeviceFactory = Callable[[], Any]
"""Returns a new, unopened object with hidapi's device methods (``hid.device``)."""


def _default_factory() -> Any:
    import hid

    return hid.device()


class RiftTracker(SourceBase):
    """A Rift DK1/DK2 as a sample source: an iterable of :class:`IMUSample`.

    Sample ``t_ns`` comes from the device counter mapped onto the host monotonic clock
    (see :class:`ReportAssembler`); ``host_ns`` is when the report reached the host.
    Gyro rad/s and accel m/s² in the HMD frame (= OpenXR head frame: +X right, +Y up,
    +Z back), mag in µT. One thread owns the device: reads with ``read_timeout_s``, a
    keep-alive of ``keepalive_interval_ms`` every ``keepalive_period_s``, and after an
    unplug (read raising OSError) an "unplugged" event and re-open attempts every
    ``reopen_interval_s`` until it is back ("reconnected"). Lost samples are "dropped" events.
    """

    def __init__(self, model: Model, path: bytes | str | None = None, *,
                 device_factory: DeviceFactory | None = None,
                 keepalive_interval_ms: int = 10_000, keepalive_period_s: float = 3.0,
                 read_timeout_s: float = 0.1, reopen_interval_s: float = 0.5,
                 anchor_reports: int = 32, queue_size: int = 16_384,
                 on_event: EventCallback | None = None) -> None:
        super().__init__(on_event)
        if model not in PRODUCT_IDS:
            raise DeviceError("rift", f"unknown model {model!r}, expected dk1 or dk2")
        self.model = model
        self._path = path.encode() if isinstance(path, str) else path
        self._factory = device_factory or _default_factory
        self._keepalive = encode_keep_alive(model, keepalive_interval_ms)
        self._keepalive_period_ns = int(keepalive_period_s * 1e9)
        self._read_timeout_ms = max(1, int(read_timeout_s * 1000))
        self._reopen_s = reopen_interval_s
        self._assembler = ReportAssembler(model, anchor_reports)
        self._queue: queue.Queue[IMUSample] = queue.Queue(maxsize=queue_size)
        self._failure: BaseException | None = None
        self._overflow_burst = 0
        self._counts = {"reports": 0, "samples": 0, "lost_samples": 0, "bad_reports": 0,
                        "keepalives_sent": 0, "reconnects": 0, "overflowed": 0}
        self.sensor_range: SensorRange | None = None
        self.sensor_config: SensorConfig | None = None
        self._dev: Any = None
        self._next_keepalive = 0
        self._open_device()  # in the caller's thread, so "not found" is the caller's error
        self._thread = threading.Thread(target=self._run, name=f"rift-{model}", daemon=True)
        self._thread.start()

    # -- public read-only state

    @property
    def where(self) -> str:
        return f"rift {self.model}" + (f" {self._path.decode(errors='replace')}" if self._path else "")

    @property
    def stats(self) -> dict[str, int]:
        """Counters: reports, samples, lost_samples, bad_reports, keepalives_sent,
        reconnects, overflowed (samples dropped because the consumer fell behind)."""
        return dict(self._counts)

    def transport_latency(self) -> LatencyStats | None:
        """Host-arrival offset of recent reports (see :class:`LatencyStats`)."""
        return self._assembler.latency_stats()

    # -- iteration

    def __iter__(self) -> Iterator[IMUSample]:
        while not self.closed:
            try:
                sample = self._queue.get(timeout=0.05)
            except queue.Empty:
                if self._failure is not None:
                    raise DeviceError(self.where, f"driver thread failed: {self._failure!r}")
                continue
            if self.closed:
                return
            yield sample

    def _close(self) -> None:
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        self._drop_device()

    # -- device thread

    def _open_device(self) -> None:
        """Open and configure; raises TrackerNotFound (OSError underneath) when absent."""
        dev = self._factory()
        try:
            if self._path is not None:
                dev.open_path(self._path)
            else:
                dev.open(VENDOR_ID, PRODUCT_IDS[self.model])
            self._configure(dev)
        except (OSError, ValueError) as exc:
            try:
                dev.close()
            except Exception:  # noqa: BLE001 - a half-open device may fail any way
                pass
            raise TrackerNotFound(self.where, f"cannot open (vendor 0x{VENDOR_ID:04x} product "
                                  f"0x{PRODUCT_IDS[self.model]:04x}): {exc}; is it plugged in and "
                                  "readable by this user (udev rule)?") from exc
        self._dev = dev

    def _configure(self, dev: Any) -> None:
        try:
            self.sensor_range = decode_sensor_range(dev.get_feature_report(FEATURE_RANGE, 9))
        except ReportError as exc:
            self.emit(DeviceEvent("info", f"{self.where}: sensor range unreadable: {exc.what}",
                                  host_ns=time.monotonic_ns()))
        try:
            config = decode_sensor_config(dev.get_feature_report(FEATURE_SENSOR_CONFIG, 8))
        except ReportError as exc:
            self.emit(DeviceEvent("info", f"{self.where}: sensor config unreadable: {exc.what}",
                                  host_ns=time.monotonic_ns()))
        else:
            flags = (config.flags | CONFIG_USE_CALIBRATION | CONFIG_AUTO_CALIBRATION) \
                & ~(CONFIG_SENSOR_COORDINATES | CONFIG_RAW_MODE)
            wanted = SensorConfig(config.command_id, flags, config.packet_interval, config.tail)
            dev.send_feature_report(encode_sensor_config(wanted))
            try:
                self.sensor_config = decode_sensor_config(
                    dev.get_feature_report(FEATURE_SENSOR_CONFIG, 8))
            except ReportError:
                self.sensor_config = wanted
            if self.sensor_config.flags & CONFIG_SENSOR_COORDINATES:
                self.emit(DeviceEvent("info", f"{self.where}: firmware kept sensor coordinates; "
                                      "axes are the chip's, not the HMD frame",
                                      host_ns=time.monotonic_ns()))
        self._send_keepalive(dev)

    def _send_keepalive(self, dev: Any) -> None:
        dev.send_feature_report(self._keepalive)
        self._counts["keepalives_sent"] += 1
        self._next_keepalive = time.monotonic_ns() + self._keepalive_period_ns

    def _drop_device(self) -> None:
        dev, self._dev = self._dev, None
        if dev is not None:
            try:
                dev.close()
            except Exception:  # noqa: BLE001 - closing a vanished device may fail any way
                pass

    def _run(self) -> None:
        try:
            while not self.closed:
                if self._dev is None:
                    self._try_reopen()
                    continue
                self._step()
        except BaseException as exc:  # noqa: BLE001 - reported to the iterating thread
            self._failure = exc

    def _try_reopen(self) -> None:
        try:
            self._open_device()
        except TrackerNotFound:
            self._closed.wait(self._reopen_s)
            return
        self._assembler.reset()
        self._counts["reconnects"] += 1
        self.emit(DeviceEvent("reconnected", f"{self.where}: device is back",
                              host_ns=time.monotonic_ns()))

    def _step(self) -> None:
        dev = self._dev
        now = time.monotonic_ns()
        try:
            if now >= self._next_keepalive:
                self._send_keepalive(dev)
                now = time.monotonic_ns()
            wait_ms = min(self._read_timeout_ms, max(1, (self._next_keepalive - now) // 1_000_000))
            data = dev.read(64, int(wait_ms))
        except (OSError, ValueError) as exc:
            if self.closed:
                return
            self._drop_device()
            self.emit(DeviceEvent("unplugged", f"{self.where}: {exc or 'read failed'}; waiting "
                                  "for it to come back", host_ns=time.monotonic_ns()))
            return
        if not data:
            return
        host_ns = time.monotonic_ns()
        self._counts["reports"] += 1
        try:
            samples, lost = self._assembler.feed(bytes(data), host_ns)
        except ReportError as exc:
            self._counts["bad_reports"] += 1
            if self._counts["bad_reports"] <= 3:
                self.emit(DeviceEvent("info", exc.line(), host_ns=host_ns))
            return
        if lost:
            self._counts["lost_samples"] += lost
            self.emit(DeviceEvent("dropped", f"{self.where}: {lost} samples lost", count=lost,
                                  host_ns=host_ns))
        for s in samples:
            try:
                self._queue.put_nowait(s)
            except queue.Full:
                self._counts["overflowed"] += 1
                self._overflow_burst += 1
                continue
            self._counts["samples"] += 1
            if self._overflow_burst:
                # The consumer caught up again: one event for the whole burst.
                self.emit(DeviceEvent("dropped", f"{self.where}: {self._overflow_burst} samples "
                                      "dropped, the consumer fell behind",
                                      count=self._overflow_burst, host_ns=host_ns))
                self._overflow_burst = 0


def open_tracker(model: Model, path: bytes | str | None = None, *,
                 device_factory: DeviceFactory | None = None, **options: Any) -> RiftTracker:
    """Open a Rift tracker of ``model`` ("dk1" or "dk2"), the first found or the hidapi
    ``path``; returns a running :class:`RiftTracker`. ``options`` are its keyword arguments
    (keep-alive period, timeouts, on_event, ...). Raises :class:`TrackerNotFound`."""
    return RiftTracker(model, path, device_factory=device_factory, **options)
