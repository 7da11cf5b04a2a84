"""Rift sample timing: turning raw reports and their host arrival times into timed IMU
samples (device counter unwrapped and anchored to the host clock), and the transport latency
statistics. No I/O and no clock: the arrival time of each report is an argument.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from devices.rift.protocol import (
    GAUSS_TO_UT,
    PRODUCT_IDS,
    SAMPLE_PERIOD_NS,
    RiftReport,
    parse_dk1_report,
    parse_dk2_report,
)
from devices.samples import IMUSample

__all__ = ["LatencyStats", "ReportAssembler"]


@dataclass(frozen=True, slots=True)
class LatencyStats:
    """Host arrival minus sample time of each report's newest sample, ns.

    The device and host clocks share no epoch, so the anchor is the fastest report of the
    last ``anchor_window`` (see :class:`ReportAssembler`): these figures are the transport delay
    *beyond* that fastest report (its jitter and queueing). count is the number of reports in
    the window.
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
    DK1, 32-bit µs on DK2) and the anchor follows the host − device offset of the fastest
    report among the last ``anchor_window`` reports (a windowed minimum), slewed towards it by at
    most ``slew_ppm`` of the device time that passed, so that samples keep the device's own
    spacing to within that (NTP's habit: slew, do not step). The first anchor is the minimum of
    the first ``anchor_reports`` reports, whose samples are held back until it is known.
    A report's timestamp belongs to its newest sample; earlier slots are 1 ms apart before it
    (LibOVR's reading). Emitted t_ns values increase strictly.

    Why a windowed minimum: each report's offset is the true clock offset plus its transport
    delay (never negative), so the fastest recent report is the best estimate of the offset,
    and the window lets the estimate follow the device crystal's drift against the host clock
    (tens of ppm: 50 ppm is 180 ms an hour, which an anchor fixed at open would add to every
    timestamp). The estimate lags a drift that raises the offset by drift × the window's span
    (50 ppm × 1 s = 50 µs at the default 1,000 reports of 1 ms); a host stall only adds slow
    reports, which never move a minimum. A smoothing filter of the offset would instead follow
    the queueing delay's mean, and one late burst would pull it. The slew (500 ppm by default,
    five times a crystal's usual ±100 ppm) corrects a start-up bias of 1 ms in 2 s of reports.

    ``feed`` returns the samples that became ready plus the number of samples lost
    (in-report overflow and timestamp gaps), and raises :class:`ReportError` for bad reports.
    """

    def __init__(self, model: str, anchor_reports: int = 32, latency_window: int = 4096,
                 resync_ns: int = 500_000_000, anchor_window: int = 1000, slew_ppm: int = 500) -> None:
        if model not in PRODUCT_IDS:
            raise ValueError(f"unknown model {model!r}")
        self.model = model
        self._parse = parse_dk1_report if model == "dk1" else parse_dk2_report
        self._wrap = 1 << (16 if model == "dk1" else 32)
        self._tick_ns = 1_000_000 if model == "dk1" else 1_000
        self._anchor_reports = max(1, anchor_reports)
        self._anchor_window = max(self._anchor_reports, anchor_window)
        self._slew_ppm = max(0, int(slew_ppm))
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
        self._reports = 0
        self._minima: deque[tuple[int, int]] = deque()   # (report number, offset ns), offsets increasing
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
        delta_ns = 0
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
                self._minima.clear()
                self._device_ns = 0
            else:
                self._device_ns += delta_ns
                gap = round(delta_ns / SAMPLE_PERIOD_NS) - report.sample_count
                if gap > 0:
                    lost += gap
        self._last_raw = report.timestamp
        self._last_host = host_ns
        self._track(host_ns - self._device_ns)
        if self._anchor is None:
            self._pending.append((report, self._device_ns, host_ns))
            if len(self._pending) < self._anchor_reports:
                return [], lost
            self._anchor = self._minima[0][1]
            pending, self._pending = self._pending, []
            out: list[IMUSample] = []
            for rep, dev, host in pending:
                out.extend(self._samples(rep, dev, host))
            return out, lost
        self._slew(self._minima[0][1], delta_ns)
        return self._samples(report, self._device_ns, host_ns), lost

    def _slew(self, target_ns: int, elapsed_ns: int) -> None:
        """Move the anchor towards ``target_ns`` by at most slew_ppm of ``elapsed_ns`` (device)."""
        step = elapsed_ns * self._slew_ppm // 1_000_000
        self._anchor += max(-step, min(step, target_ns - self._anchor))

    def _track(self, offset_ns: int) -> None:
        """Add one report's host − device offset to the windowed minimum (amortised O(1): the
        deque keeps only the reports that can still become the window's minimum)."""
        self._reports += 1
        m = self._minima
        while m and m[-1][1] >= offset_ns:
            m.pop()
        m.append((self._reports, offset_ns))
        while m[0][0] <= self._reports - self._anchor_window:
            m.popleft()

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
