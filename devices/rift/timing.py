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
