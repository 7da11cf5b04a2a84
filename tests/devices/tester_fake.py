"""A fake Oculus Latency Tester on a fake USB bus, written from the firmware's byte layouts
(facebookarchive/LatencyTester, Firmware/feature_reports.c, trigger_packet.c, sample_packet.c,
main.c, calibrate.c) and sharing no code with devices/latency_tester: every field is put at its
byte offset by hand, little-endian, with int.to_bytes.

What it emulates of the firmware: a 1 ms tick counter (u16) at ``tick_phase_ns`` + k ms on the
host clock; feature report 5 sets the threshold, 7 calibrates (black or white level of each
channel from the photodiode's current reading, calibrated sample = 255 (raw - black) /
(white - black), clamped), 8 starts a test: the report reaches the device ``out_ns`` after the
host sent it, at tick k; "test started" (report 3) leaves at once and reaches the host ``in_ns``
later; from tick k+1 on, each tick's calibrated sample is compared with the target (every channel
within the threshold), and the first match sends "colour detected" (report 2, elapsed = that
tick - k) ``in_ns`` later. ``photodiode(t_ns)`` is the panel's linear light at the tester, 0..1,
at host times t (an int64 array: the pending ticks are read at once); the sensor reads raw =
12 + 480 x that.

``FakeTesterBus(...).device`` is a device factory with hidapi's device methods. The clock is the
real monotonic one: the daemon under test runs on it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

__all__ = ["FakeTesterBus", "FakeTesterDevice", "report_color_detected", "report_test_started", "report_button",
           "report_samples", "parse_feature"]

VENDOR, PRODUCT = 0x2833, 0x0101
MS = 1_000_000


def _u16(v: int) -> bytes:
    return (v & 0xFFFF).to_bytes(2, "little")


def report_test_started(command_id: int, tick: int, target: tuple[int, int, int]) -> bytes:
    """Report 3, 8 bytes: 0 id; 1-2 command id; 3-4 timestamp; 5-7 target."""
    return bytes([3]) + _u16(command_id) + _u16(tick) + bytes(target)


def report_color_detected(command_id: int, tick: int, elapsed: int, value: tuple[int, int, int],
                          target: tuple[int, int, int]) -> bytes:
    """Report 2, 13 bytes: 0 id; 1-2 command id; 3-4 timestamp; 5-6 elapsed; 7-9 value; 10-12 target."""
    return bytes([2]) + _u16(command_id) + _u16(tick) + _u16(min(elapsed, 0xFFFF)) + bytes(value) + bytes(target)


def report_button(count: int, tick: int) -> bytes:
    """Report 4, 5 bytes: 0 id; 1-2 press count; 3-4 timestamp."""
    return bytes([4]) + _u16(count) + _u16(tick)


def report_samples(tick: int, samples: list[tuple[int, int, int]]) -> bytes:
    """Report 1, 64 bytes: 0 id; 1 count; 2-3 timestamp of the first; 4.. R, G, B each; zero padded."""
    body = bytes([1, len(samples)]) + _u16(tick) + b"".join(bytes(s) for s in samples)
    return body + bytes(64 - len(body))


def parse_feature(data: bytes) -> tuple[str, dict]:
    """The fake's own reading of a feature report, by byte offset."""
    rid = data[0]
    if rid == 5 and len(data) == 5:
        return "config", {"send_samples": data[1] & 1, "threshold": (data[2], data[3], data[4])}
    if rid == 7 and len(data) == 4:
        return "calibrate", {"color": (data[1], data[2], data[3])}
    if rid == 8 and len(data) == 6:
        return "start", {"command_id": data[1] | (data[2] << 8), "target": (data[3], data[4], data[5])}
    if rid == 9 and len(data) == 6:
        return "display", {"mode": data[1], "value": int.from_bytes(data[2:6], "little")}
    if rid == 6:
        return "dfu", {}
    raise ValueError(f"bad feature report {data.hex()}")


class FakeTesterBus:
    """One fake tester (see the module docstring). Options for the negative tests: ``answer``
    False: takes feature reports and never sends anything; ``junk``: reports (bytes) sent instead
    of every answer; ``unplug()``: every handle fails the way hidapi does (OSError)."""

    def __init__(self, photodiode: Callable[[int], float] | None = None, *, out_ns: int = 400_000, in_ns: int = 600_000,
                 tick_phase_ns: int = 317_000, answer: bool = True, junk: list[bytes] | None = None) -> None:
        self.photodiode = photodiode or (lambda t: 0.0)
        self.out_ns, self.in_ns, self.phase = out_ns, in_ns, tick_phase_ns
        self.answer, self.junk = answer, list(junk or [])
        self.connected = True
        self.features: list[tuple[int, bytes]] = []      # (host ns sent, bytes), every feature report
        self.threshold = (128, 128, 255)                 # the firmware's power-up default
        self.black = [1.0, 1.0, 1.0]
        self.white = [64.0, 111.0, 81.0]                 # calibrate.c's defaults
        self._cond = threading.Condition()
        self._outbox: list[tuple[int, bytes]] = []       # (host arrival ns, report)
        self._test: dict | None = None                   # the running test: command, target, tick k
        self.detections: list[dict] = []                 # what the fake decided, for the tests
        self.started_at: dict[int, int] = {}             # command id -> when its "test started" became readable
        self.opens = 0

    # -- the firmware
    def _tick_of(self, t_ns: int) -> int:
        return (t_ns - self.phase) // MS

    def _raw(self, t_ns) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t_ns, dtype=np.int64))
        light = np.broadcast_to(np.asarray(self.photodiode(t), dtype=np.float64), t.shape)
        return 12.0 + 480.0 * light

    def _samples(self, t_ns: np.ndarray) -> np.ndarray:
        """(ticks, 3) calibrated samples, as calibrate.c computes them (truncated to integers)."""
        raw = self._raw(t_ns)[:, None]
        black, white = np.array(self.black), np.array(self.white)
        span = white - black
        with np.errstate(divide="ignore", invalid="ignore"):
            v = np.where((span > 0) & (raw > black), 255.0 / span * (raw - black), 0.0)
        return np.minimum(255.0, v).astype(np.int64)

    def _deliver(self, arrival: int, report: bytes) -> None:
        if self.junk:
            report = self.junk[len(self._outbox) % len(self.junk)]
        self._outbox.append((arrival, report))
        self._outbox.sort(key=lambda x: x[0])

    def _feature(self, data: bytes, sent_ns: int) -> None:
        self.features.append((sent_ns, data))
        kind, f = parse_feature(data)
        at = sent_ns + self.out_ns
        if kind == "config":
            self.threshold = f["threshold"]
        elif kind == "calibrate":
            raw = float(self._raw(at)[0])
            for c, v in enumerate(f["color"]):
                if v == 0:
                    self.black[c] = float(int(raw))
                elif v == 255:
                    self.white[c] = float(int(raw))
        elif kind == "start" and self.answer:
            k = self._tick_of(at)
            self._test = {"command_id": f["command_id"], "target": f["target"], "tick": k, "next": k + 1, "received_ns": at}
            self.started_at[f["command_id"]] = at + self.in_ns
            self._deliver(at + self.in_ns, report_test_started(f["command_id"], k, f["target"]))

    def _advance(self, now_ns: int) -> None:
        """Run the detection over the ticks up to host time ``now_ns`` (all pending ticks at once)."""
        t = self._test
        if t is None:
            return
        last = self._tick_of(now_ns)
        if last < t["next"]:
            return
        ticks = np.arange(t["next"], last + 1)
        samples = self._samples(self.phase + ticks * MS)
        match = (np.abs(samples - np.array(t["target"])) <= np.array(self.threshold)).all(axis=1)
        if not match.any():
            t["next"] = last + 1
            return
        i = int(np.argmax(match))
        tick, s = int(ticks[i]), tuple(int(v) for v in samples[i])
        tick_ns = self.phase + tick * MS
        elapsed = tick - t["tick"]
        self.detections.append({"command_id": t["command_id"], "tick_ns": tick_ns, "elapsed": elapsed,
                                "received_ns": t["received_ns"]})
        self._deliver(tick_ns + self.in_ns, report_color_detected(t["command_id"], tick, elapsed, s, t["target"]))
        self._test = None

    # -- what tests do
    def unplug(self) -> None:
        with self._cond:
            self.connected = False
            self._cond.notify_all()

    def press_button(self) -> None:
        with self._cond:
            now = time.monotonic_ns()
            self._deliver(now + self.in_ns, report_button(1, self._tick_of(now)))

    def push(self, report: bytes) -> None:
        with self._cond:
            self._outbox.append((time.monotonic_ns(), report))

    def device(self) -> "FakeTesterDevice":
        return FakeTesterDevice(self)


class FakeTesterDevice:
    """hidapi's device methods over a :class:`FakeTesterBus`."""

    def __init__(self, bus: FakeTesterBus) -> None:
        self._bus = bus
        self._open = False

    def _check(self) -> None:
        if not self._open:
            raise ValueError("not open")
        if not self._bus.connected:
            raise OSError("read error")

    def open(self, vendor_id: int = 0, product_id: int = 0, serial_number: str | None = None) -> None:
        if (vendor_id, product_id) != (VENDOR, PRODUCT) or not self._bus.connected:
            raise OSError("open failed")
        self._open = True
        self._bus.opens += 1

    def open_path(self, path: bytes) -> None:
        if path != b"fake:tester" or not self._bus.connected:
            raise OSError("open failed")
        self._open = True
        self._bus.opens += 1

    def send_feature_report(self, data) -> int:
        raw = bytes(data)
        with self._bus._cond:
            self._check()
            self._bus._feature(raw, time.monotonic_ns())
        return len(raw)

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        bus = self._bus
        deadline = time.monotonic_ns() + timeout_ms * MS
        with bus._cond:
            while True:
                self._check()
                now = time.monotonic_ns()
                bus._advance(now)
                if bus._outbox and bus._outbox[0][0] <= now:
                    return list(bus._outbox.pop(0)[1][:max_length])
                if now >= deadline:
                    return []
                bus._cond.wait(min(0.0005, (deadline - now) / 1e9))

    def close(self) -> None:
        self._open = False
