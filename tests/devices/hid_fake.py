"""A fake Rift on a fake USB bus, for driving devices.rift without hardware.

The encoder here is written from the byte layout in the issue and deliberately shares no code
with devices/rift.py or devices/bitfields.py: 21-bit values are packed through bit strings and
every field is placed at its byte offset by hand.

:class:`FakeRiftBus` holds the reports the "device" will send and records every feature report
the driver writes (keep-alives included); ``bus.device`` is a device factory with hidapi's
device methods (``open``, ``open_path``, ``read``, ``send_feature_report``,
``get_feature_report``, ``close``). ``bus.unplug()`` makes every open handle fail the way
hidapi does (OSError) and refuses opens until ``bus.replug()``.

With a :class:`FakeClock` (``FakeRiftBus(model, clock=...)``, the same clock passed to the
driver) time is the fake device's to move: a read that returns a report sets the clock to that
report's arrival time, a read that times out moves it on by the timeout, and feature reports
are stamped with it; so host arrival times and the keep-alive schedule are exact numbers.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

__all__ = ["pack21", "RawSample", "encode_dk1", "encode_dk2", "FakeRiftBus", "FakeHidDevice", "FakeClock"]

VENDOR = 0x2833
PRODUCTS = {"dk1": 0x0001, "dk2": 0x0021}


def _bits(value: int, width: int) -> str:
    """Two's-complement bit string of ``value``, most significant bit first."""
    if not -(1 << (width - 1)) <= value < (1 << (width - 1)):
        raise ValueError(f"{value} does not fit {width} signed bits")
    return format(value & ((1 << width) - 1), f"0{width}b")


def pack21(x: int, y: int, z: int) -> bytes:
    """x, y, z as 21 bits each, most significant bit first, then one unused 0 bit."""
    bits = _bits(x, 21) + _bits(y, 21) + _bits(z, 21) + "0"
    return bytes(int(bits[i:i + 8], 2) for i in range(0, 64, 8))


def _le(value: int, size: int, signed: bool = False) -> bytes:
    return value.to_bytes(size, "little", signed=signed)


@dataclass(frozen=True)
class RawSample:
    """Raw counts as the device sends them: accel 1e-4 m/s², gyro 1e-4 rad/s."""

    accel: tuple[int, int, int]
    gyro: tuple[int, int, int]


def encode_dk1(samples: Sequence[RawSample], *, timestamp: int, count: int | None = None,
               command_id: int = 0, temperature: int = 0, mag: tuple[int, int, int] = (0, 0, 0),
               length: int = 62) -> bytes:
    """A DK1 report: id 1; 1 count; 2-3 timestamp; 4-5 command; 6-7 temperature; slots at
    8 + 16 i; 56-61 magnetometer. Unused slots stay zero."""
    out = bytearray(length)
    out[0] = 1
    out[1] = len(samples) if count is None else count
    out[2:4] = _le(timestamp, 2)
    out[4:6] = _le(command_id, 2)
    out[6:8] = _le(temperature, 2, signed=True)
    for i, s in enumerate(samples[:3]):
        out[8 + 16 * i: 16 + 16 * i] = pack21(*s.accel)
        out[16 + 16 * i: 24 + 16 * i] = pack21(*s.gyro)
    for k, v in enumerate(mag):
        out[56 + 2 * k: 58 + 2 * k] = _le(v, 2, signed=True)
    return bytes(out)


def encode_dk2(samples: Sequence[RawSample], *, timestamp: int, count: int | None = None,
               running: int = 0, command_id: int = 0, temperature: int = 0,
               mag: tuple[int, int, int] = (0, 0, 0)) -> bytes:
    """A DK2 report: id 11; 1-2 command; 3 count; 4-5 running count; 6-7 temperature;
    8-11 timestamp µs; slots at 12 + 16 i; 44-49 magnetometer; 64 bytes."""
    out = bytearray(64)
    out[0] = 11
    out[1:3] = _le(command_id, 2)
    out[3] = len(samples) if count is None else count
    out[4:6] = _le(running, 2)
    out[6:8] = _le(temperature, 2, signed=True)
    out[8:12] = _le(timestamp, 4)
    for i, s in enumerate(samples[:2]):
        out[12 + 16 * i: 20 + 16 * i] = pack21(*s.accel)
        out[20 + 16 * i: 28 + 16 * i] = pack21(*s.gyro)
    for k, v in enumerate(mag):
        out[44 + 2 * k: 46 + 2 * k] = _le(v, 2, signed=True)
    return bytes(out)


class FakeClock:
    """A host clock (int ns) that only the fake device moves (see the module docstring)."""

    def __init__(self, start_ns: int = 0) -> None:
        self.now = start_ns

    def __call__(self) -> int:
        return self.now


class FakeRiftBus:
    """One fake Rift that can be unplugged and plugged back; the driver's device factory."""

    def __init__(self, model: str, *, config_flags: int = 0x40, packet_interval: int = 0,
                 sticky_sensor_coordinates: bool = False, clock: FakeClock | None = None) -> None:
        self.model = model
        self.clock = clock
        self.connected = True
        self.generation = 0
        self._cond = threading.Condition()
        self._reports: deque[tuple[int, bytes]] = deque()
        self.feature_writes: list[tuple[int, bytes]] = []
        self.feature_threads: list[str] = []  # name of the thread that sent each feature report
        self.opens = 0
        self.closes = 0
        # Feature report 2, DK1 layout: id, command u16, flags, packet interval, keep-alive u16.
        self.config = bytearray([2, 0, 0, config_flags, packet_interval]) + _le(1000, 2)
        self.sticky = sticky_sensor_coordinates
        self.range = bytes([4, 0, 0, 4]) + _le(2000, 2) + _le(2500, 2)

    # -- what tests do

    def push(self, *reports: bytes, period_s: float = 0.0, at_ns: Sequence[int] | None = None) -> None:
        """Queue reports; with ``period_s`` they become readable that far apart, from now;
        ``at_ns``: their arrival times on the bus's clock (fake or monotonic), one each."""
        start = self._now()
        times = list(at_ns) if at_ns is not None else [start + int(i * period_s * 1e9) for i in range(len(reports))]
        with self._cond:
            for t, r in zip(times, reports, strict=True):
                self._reports.append((t, r))
            self._cond.notify_all()

    def _now(self) -> int:
        return self.clock() if self.clock is not None else time.monotonic_ns()

    def unplug(self) -> None:
        with self._cond:
            self.connected = False
            self.generation += 1
            self._reports.clear()
            self._cond.notify_all()

    def replug(self) -> None:
        with self._cond:
            self.connected = True
            self._cond.notify_all()

    @property
    def keepalives(self) -> list[tuple[int, bytes]]:
        """(host_ns, bytes) of every keep-alive feature report received (id 8 or 17)."""
        return [(t, d) for t, d in self.feature_writes if d and d[0] in (8, 17)]

    def pending(self) -> int:
        with self._cond:
            return len(self._reports)

    def device(self) -> "FakeHidDevice":
        return FakeHidDevice(self)

    # -- what the fake device does

    def _record_feature(self, data: bytes) -> None:
        self.feature_writes.append((self._now(), data))
        self.feature_threads.append(threading.current_thread().name)
        if data[0] == 2 and len(data) >= 5:
            flags = data[3] | (0x40 if self.sticky else 0)
            self.config[1:5] = bytes([data[1], data[2], flags, data[4]])


class FakeHidDevice:
    """hidapi's device methods over a :class:`FakeRiftBus`."""

    def __init__(self, bus: FakeRiftBus) -> None:
        self._bus = bus
        self._generation: int | None = None

    def _check(self) -> None:
        if self._generation is None:
            raise ValueError("not open")
        if not self._bus.connected or self._generation != self._bus.generation:
            raise OSError("read error")

    def open(self, vendor_id: int = 0, product_id: int = 0, serial_number: str | None = None) -> None:
        bus = self._bus
        if (vendor_id, product_id) != (VENDOR, PRODUCTS[bus.model]) or not bus.connected:
            raise OSError("open failed")
        self._generation = bus.generation
        bus.opens += 1

    def open_path(self, path: bytes) -> None:
        if path != b"fake:rift" or not self._bus.connected:
            raise OSError("open failed")
        self._generation = self._bus.generation
        self._bus.opens += 1

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        bus = self._bus
        if bus.clock is not None:
            return self._read_fake_time(max_length, timeout_ms)
        deadline = time.monotonic_ns() + timeout_ms * 1_000_000
        with bus._cond:
            while True:
                self._check()
                now = time.monotonic_ns()
                if bus._reports and bus._reports[0][0] <= now:
                    return list(bus._reports.popleft()[1][:max_length])
                if now >= deadline:
                    return []
                wake = deadline if not bus._reports else min(deadline, bus._reports[0][0])
                bus._cond.wait(max(0.0, (wake - now) / 1e9))

    def _read_fake_time(self, max_length: int, timeout_ms: int) -> list[int]:
        bus, clock = self._bus, self._bus.clock
        with bus._cond:
            self._check()
            deadline = clock.now + timeout_ms * 1_000_000
            if bus._reports and bus._reports[0][0] <= deadline:
                arrival, report = bus._reports.popleft()
                clock.now = max(clock.now, arrival)
                return list(report[:max_length])
            clock.now = deadline
            bus._cond.wait(0.001)  # let real time pass too, so an idle driver does not spin
            return []

    def send_feature_report(self, data: Iterable[int]) -> int:
        raw = bytes(data)
        with self._bus._cond:
            self._check()
            self._bus._record_feature(raw)
        return len(raw)

    def get_feature_report(self, report_num: int, max_length: int) -> list[int]:
        with self._bus._cond:
            self._check()
            if report_num == 2:
                return list(self._bus.config[:max_length])
            if report_num == 4:
                return list(self._bus.range[:max_length])
        raise OSError(f"feature report {report_num} not supported")

    def close(self) -> None:
        if self._generation is not None:
            self._bus.closes += 1
        self._generation = None
