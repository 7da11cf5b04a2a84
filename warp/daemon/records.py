"""The daemon's per-refresh record (ILLIXR's motion-to-photon record, SteamVR's frame timing),
kept in a fixed-size ring, and the summary ``--stats-out`` and ``warpd stats`` report.

One row per refresh, every time int64 ns on the monotonic clock (-1: did not happen):
``refresh`` index, ``vsync``, ``wake_target`` (when the pacer said to wake), ``wake`` (when the
loop woke), ``pose_sample`` (the instant the pose sample the warp used describes; the newest
band's in continuous mode), ``warp_start``, ``warp_end`` (GPU done), ``photon_first`` and
``photon_last`` (first and last scanline of the panel), ``content_age`` (first-line photon time -
when the shown frame's client started it), ``frame`` (client frame id, -1 none), ``new`` (1 a new
client frame, 0 re-warped), ``missed`` (the warp ended after its deadline), ``faded`` (a fade
was applied), ``comp_time`` (the pacer's budget), ``p2p_mean`` (mean pose-to-photon over the
sampled lines), ``warp_work`` (time spent warping: warp_end - warp_start, or in continuous mode
the sum of the bands' own times, without the waits between them). The ring also keeps pose-to-photon of :data:`SAMPLED_LINES` evenly spaced scan
positions per refresh, over which the summary's ``pose_to_photon_ms`` is computed.
"""

from __future__ import annotations

import csv
import io
import json

import numpy as np

__all__ = ["RECORD_DTYPE", "SAMPLED_LINES", "RecordRing", "summary", "percentiles_ms", "CSV_FIELDS"]

SAMPLED_LINES = 33
RECORD_DTYPE = np.dtype([
    ("refresh", "<i8"), ("vsync", "<i8"), ("wake_target", "<i8"), ("wake", "<i8"), ("pose_sample", "<i8"),
    ("warp_start", "<i8"), ("warp_end", "<i8"), ("photon_first", "<i8"), ("photon_last", "<i8"),
    ("content_age", "<i8"), ("frame", "<i8"), ("new", "<i1"), ("missed", "<i1"), ("faded", "<i1"),
    ("comp_time", "<i8"), ("p2p_mean", "<i8"), ("warp_work", "<i8"),
])
CSV_FIELDS = RECORD_DTYPE.names


def percentiles_ms(x_ns: np.ndarray) -> dict[str, float | None]:
    """p50, p99, max, mean in ms (None for an empty array)."""
    x = np.asarray(x_ns, dtype=np.float64) / 1e6
    if x.size == 0:
        return {"p50": None, "p99": None, "max": None, "mean": None}
    return {"p50": round(float(np.percentile(x, 50)), 4), "p99": round(float(np.percentile(x, 99)), 4),
            "max": round(float(x.max()), 4), "mean": round(float(x.mean()), 4)}


class RecordRing:
    """The last ``capacity`` refresh records (and their sampled pose-to-photon lines)."""

    def __init__(self, capacity: int = 65536) -> None:
        self.capacity = int(capacity)
        self._rows = np.zeros(self.capacity, RECORD_DTYPE)
        self._lines = np.zeros((self.capacity, SAMPLED_LINES), np.int64)
        self.count = 0  # records ever added

    def add(self, row: dict, p2p_lines: np.ndarray) -> None:
        i = self.count % self.capacity
        r = self._rows[i]
        for k in CSV_FIELDS:
            r[k] = row.get(k, -1)
        self._lines[i] = p2p_lines
        self.count += 1

    def _order(self) -> np.ndarray:
        n = min(self.count, self.capacity)
        start = (self.count - n) % self.capacity
        return (start + np.arange(n)) % self.capacity

    def rows(self, last: int | None = None) -> np.ndarray:
        """The kept records, oldest first (the ``last`` N when given)."""
        idx = self._order()
        if last is not None:
            idx = idx[-last:] if last > 0 else idx[:0]
        return self._rows[idx].copy()

    def lines(self, last: int | None = None) -> np.ndarray:
        idx = self._order()
        if last is not None:
            idx = idx[-last:] if last > 0 else idx[:0]
        return self._lines[idx].copy()

    def csv_text(self) -> str:
        out = io.StringIO()
        w = csv.writer(out, lineterminator="\n")
        w.writerow(CSV_FIELDS)
        for r in self.rows():
            w.writerow([int(r[k]) for k in CSV_FIELDS])
        return out.getvalue()


def summary(rows: np.ndarray, lines: np.ndarray, counters: dict) -> dict:
    """The stats of ``rows`` (with their sampled lines) plus the daemon's counters.

    Keys: refreshes, missed, new_frames, rewarped, faded, clients_dropped (from counters),
    wake_jitter_ms (wake - wake_target), warp_ms (warp_end - warp_start) and pose_to_photon_ms
    (photon time of every sampled line - the pose sample that drew it), each with p50, p99, max,
    mean (warp_ms is the warp_work column: in continuous mode the bands' own times, summed),
    mean; and the counters given (tracker events, clients, ...)."""
    shown = rows[rows["frame"] >= 0]
    out = {
        "refreshes": int(len(rows)),
        "missed": int(rows["missed"].sum()),
        "new_frames": int(rows["new"].sum()),
        "rewarped": int(((rows["new"] == 0) & (rows["frame"] >= 0)).sum()),
        "faded": int(rows["faded"].sum()),
        "clients_dropped": int(counters.get("clients_dropped", 0)),
        "wake_jitter_ms": percentiles_ms(rows["wake"] - rows["wake_target"]),
        "warp_ms": percentiles_ms(rows["warp_work"]),
        "pose_to_photon_ms": percentiles_ms(lines.ravel()),
        "pose_to_first_photon_ms": percentiles_ms(rows["photon_first"] - rows["pose_sample"]),
        "content_age_ms": percentiles_ms(shown["content_age"]),
        "no_frame": int((rows["frame"] < 0).sum()),
    }
    for k, v in counters.items():
        out.setdefault(k, v)
    return out


def dumps(obj: dict) -> str:
    return json.dumps(obj, indent=2, sort_keys=False)
