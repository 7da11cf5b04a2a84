"""The Rift DK1/DK2 driver: one thread that owns the HID device (hidapi), reads reports with a
timeout, sends the keep-alive feature report, turns reports into
:class:`~devices.samples.IMUSample` objects timed by the device's own counter
(:mod:`devices.rift.timing`), and re-opens the device after it was unplugged.

Every host time it uses (report arrival, keep-alive schedule, event times) comes from the
injected ``clock`` (default ``time.monotonic_ns``), so its timing is tested with a fake clock.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from devices.errors import DeviceError
from devices.rift.protocol import (
    CONFIG_AUTO_CALIBRATION,
    CONFIG_RAW_MODE,
    CONFIG_SENSOR_COORDINATES,
    CONFIG_USE_CALIBRATION,
    FEATURE_RANGE,
    FEATURE_SENSOR_CONFIG,
    PRODUCT_IDS,
    VENDOR_ID,
    Model,
    ReportError,
    SensorConfig,
    SensorRange,
    decode_sensor_config,
    decode_sensor_range,
    encode_keep_alive,
    encode_sensor_config,
)
from devices.rift.timing import LatencyStats, ReportAssembler
from devices.samples import IMUSample
from devices.source import Clock, DeviceEvent, EventCallback, SourceBase

__all__ = ["TrackerNotFound", "DeviceFactory", "enumerate_trackers", "RiftTracker", "open_tracker"]


class TrackerNotFound(DeviceError):
    """No Rift of the requested model could be opened."""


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


DeviceFactory = Callable[[], Any]
"""Returns a new, unopened object with hidapi's device methods (``hid.device``)."""


def _default_factory() -> Any:
    import hid

    return hid.device()


class RiftTracker(SourceBase):
    """A Rift DK1/DK2 as a sample source: an iterable of :class:`IMUSample`.

    Sample ``t_ns`` comes from the device counter mapped onto the host clock
    (see :class:`ReportAssembler`); ``host_ns`` is when the report reached the host.
    Gyro rad/s and accel m/s² in the HMD frame (= OpenXR head frame: +X right, +Y up,
    +Z back), mag in µT. One thread owns the device: reads with ``read_timeout_s``, a
    keep-alive of ``keepalive_interval_ms`` every ``keepalive_period_s``, and after an
    unplug (read raising OSError) an "unplugged" event and re-open attempts every
    ``reopen_interval_s`` until it is back ("reconnected"). Lost samples are "dropped" events.
    ``clock``: the host clock (int ns) for arrival times, the keep-alive schedule and event
    times; ``time.monotonic_ns`` unless a test passes a fake one.
    """

    def __init__(self, model: Model, path: bytes | str | None = None, *,
                 device_factory: DeviceFactory | None = None,
                 keepalive_interval_ms: int = 10_000, keepalive_period_s: float = 3.0,
                 read_timeout_s: float = 0.1, reopen_interval_s: float = 0.5,
                 anchor_reports: int = 32, queue_size: int = 16_384,
                 on_event: EventCallback | None = None, clock: Clock = time.monotonic_ns) -> None:
        super().__init__(on_event)
        self._clock = clock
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
                                  host_ns=self._clock()))
        try:
            config = decode_sensor_config(dev.get_feature_report(FEATURE_SENSOR_CONFIG, 8))
        except ReportError as exc:
            self.emit(DeviceEvent("info", f"{self.where}: sensor config unreadable: {exc.what}",
                                  host_ns=self._clock()))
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
                                      host_ns=self._clock()))
        self._send_keepalive(dev)

    def _send_keepalive(self, dev: Any) -> None:
        dev.send_feature_report(self._keepalive)
        self._counts["keepalives_sent"] += 1
        self._next_keepalive = self._clock() + self._keepalive_period_ns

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
                              host_ns=self._clock()))

    def _step(self) -> None:
        dev = self._dev
        now = self._clock()
        try:
            if now >= self._next_keepalive:
                self._send_keepalive(dev)
                now = self._clock()
            wait_ms = min(self._read_timeout_ms, max(1, (self._next_keepalive - now) // 1_000_000))
            data = dev.read(64, int(wait_ms))
        except (OSError, ValueError) as exc:
            if self.closed:
                return
            self._drop_device()
            self.emit(DeviceEvent("unplugged", f"{self.where}: {exc or 'read failed'}; waiting "
                                  "for it to come back", host_ns=self._clock()))
            return
        if not data:
            return
        host_ns = self._clock()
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
