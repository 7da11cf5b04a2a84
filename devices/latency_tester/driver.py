"""The Oculus Latency Tester over hidapi: one thread owns the device, sends the feature reports
queued with :meth:`LatencyTester.send` and reads input reports with a short timeout, each
stamped with its arrival time on the injected ``clock`` (default ``time.monotonic_ns``).

The refresh loop that drives the test never blocks on USB: it queues reports and takes what
arrived (:meth:`LatencyTester.take`). A read or write failing (the tester unplugged) ends the
driver with :attr:`LatencyTester.failure` set; junk reports are counted and skipped.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import Any

from devices.errors import DeviceError
from devices.latency_tester.protocol import PRODUCT_ID, VENDOR_ID, InputReport, ReportError, decode_input
from devices.source import Clock

__all__ = ["TesterNotFound", "LatencyTester", "enumerate_testers", "open_tester", "tester_path"]


class TesterNotFound(DeviceError):
    """No latency tester could be opened."""


def enumerate_testers() -> list[dict]:
    """The latency testers hidapi sees: ``path`` (str, for ``hid:PATH``), ``serial_number``,
    ``product_string``."""
    import hid

    out = []
    for info in hid.enumerate(VENDOR_ID, PRODUCT_ID):
        path = info.get("path")
        out.append({"path": path.decode(errors="replace") if isinstance(path, bytes) else path,
                    "serial_number": info.get("serial_number") or "", "product_string": info.get("product_string") or ""})
    return out


def _default_factory() -> Any:
    import hid

    return hid.device()


class LatencyTester:
    """An open tester. ``send(report)`` queues a feature report (sent by the driver's thread, in
    order); ``take()`` returns the input reports that arrived since, as (arrival ns, report);
    ``failure`` is the one-line reason the driver stopped (None while it runs); ``stats``:
    reports, bad_reports, features_sent, and the first bad report's error."""

    where = "latency tester"

    def __init__(self, path: bytes | str | None = None, *, device_factory: Callable[[], Any] | None = None,
                 clock: Clock = time.monotonic_ns, read_timeout_ms: int = 1) -> None:
        self._clock = clock
        self._path = path.encode() if isinstance(path, str) else path
        self._timeout_ms = max(1, int(read_timeout_ms))
        self._out: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self._in: queue.SimpleQueue[tuple[int, InputReport]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self.failure: str | None = None
        self.stats: dict = {"reports": 0, "bad_reports": 0, "features_sent": 0, "first_bad_report": None}
        dev = (device_factory or _default_factory)()
        try:
            if self._path is not None:
                dev.open_path(self._path)
            else:
                dev.open(VENDOR_ID, PRODUCT_ID)
        except (OSError, ValueError) as exc:
            raise TesterNotFound(self.where, f"cannot open {'path ' + self._path.decode(errors='replace') if self._path else ''}"
                                 f"(vendor 0x{VENDOR_ID:04x} product 0x{PRODUCT_ID:04x}): {exc or 'not found'}; is it "
                                 "plugged in and readable by this user (udev rule)?") from None
        self._dev = dev
        self._thread = threading.Thread(target=self._run, name="latency-tester", daemon=True)
        self._thread.start()

    def send(self, report: bytes) -> None:
        self._out.put(bytes(report))

    def take(self) -> list[tuple[int, InputReport]]:
        out = []
        while True:
            try:
                out.append(self._in.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        try:
            self._dev.close()
        except Exception:  # noqa: BLE001 - closing a vanished device may fail any way
            pass

    def __enter__(self) -> "LatencyTester":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _run(self) -> None:
        dev = self._dev
        try:
            while not self._stop.is_set():
                while True:
                    try:
                        report = self._out.get_nowait()
                    except queue.Empty:
                        break
                    dev.send_feature_report(report)
                    self.stats["features_sent"] += 1
                data = dev.read(64, self._timeout_ms)
                if not data:
                    continue
                arrival = self._clock()
                self.stats["reports"] += 1
                try:
                    self._in.put((arrival, decode_input(bytes(data))))
                except ReportError as err:
                    self.stats["bad_reports"] += 1
                    if self.stats["first_bad_report"] is None:
                        self.stats["first_bad_report"] = err.what
        except (OSError, ValueError) as exc:
            if not self._stop.is_set():
                self.failure = f"unplugged or unreadable ({exc or 'read failed'})"
        except Exception as exc:  # noqa: BLE001 - reported to the loop, never a traceback there
            self.failure = f"driver failed: {exc!r}"


def tester_path(spec: str) -> str | None:
    """The hidapi path of a tester spec: ``hid`` (None: the first tester found) or ``hid:PATH``."""
    kind, sep, path = str(spec).partition(":")
    if kind != "hid" or (sep and not path):
        raise DeviceError("--latency-tester", f"expected hid or hid:PATH, got {spec!r}")
    return path or None


def open_tester(spec: str = "hid", *, device_factory: Callable[[], Any] | None = None, **options: Any) -> LatencyTester:
    """``hid`` (the first tester) or ``hid:PATH`` (hidapi's path, see :func:`enumerate_testers`)."""
    return LatencyTester(tester_path(spec), device_factory=device_factory, **options)
