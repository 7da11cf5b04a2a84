"""What the panel showed at every vsync (ILLIXR's motion-to-photon record, SteamVR's frame
timing), kept in a fixed-size ring, and the summary ``--stats-out`` and ``warpd stats`` report.

One row per vsync of the virtual display, every time int64 ns on the monotonic clock (-1: did
not happen). ``shown`` says what was on screen during that refresh:

* ``new``: a client frame the panel did not show before, warped for this refresh, done by its
  deadline;
* ``rewarp``: the client frame on screen warped again for this refresh;
* ``repeat``: no image warped for this refresh was ready at scanout (the warp ended after the
  vsync, a band after its scanout began, or no refresh was attempted for this vsync): the panel
  scanned out the newest image that was complete, the previous refresh's (continuous: the lines
  of a late band show the previous image);
* ``black``: a client frame so far past the warp age limit that every line was faded out
  (warp.limits; a partly faded frame is new or rewarp with ``faded`` 1);
* ``none``: no client frame yet (a clear).

``frame`` is the client frame on screen (-1 none), ``pose_sample`` the instant of the pose sample
that image was warped for (the first scanline's), ``photon_first``/``photon_last`` this
refresh's photon times of the panel's first and last scanline, ``p2p_mean`` the mean over
:data:`SAMPLED_LINES` evenly spaced scan positions of this refresh's photon time minus the pose
sample of the image those lines showed: a repeat's is the repeated image's sample to *this*
refresh's photons, so no figure is ever negative. ``warp_start``, ``warp_end`` (GPU done),
``warp_work`` (warp time told to the pacer: continuous, the bands' own times summed),
``comp_time`` (the waking pacer's budget), ``miss_cause`` (for a repeat, see :func:`miss_cause`,
else empty), ``predict_at`` (when the pacer was asked), ``wake_target``, ``wake``, ``warped``
(the client frame this refresh's warp drew, -1: an idle clear or no warp), ``pose_read`` (time
spent reading the tracker during the warp), ``served_until`` (when the loop last finished serving
a client before this refresh's warp), ``budget`` (the compositor time the refresh was woken with),
``content_age`` (first-line photon - when the shown frame's client was answered), ``new`` and
``missed`` (1 where ``shown`` is new, repeat), ``faded`` (1: the image shown was faded, partly
or wholly) and ``late_bands`` (continuous: bit b set when this refresh's band b, in scan order,
was done after its scanout began; those lines showed the image on screen before; 0 none late,
-1 no warp).
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

# what the panel shows, by the one rule of the daemon and the model
from warp.panel import BLACK, NEW, NONE, REPEAT, REWARP, SAMPLED_LINES, SHOWN, Image, Panel

__all__ = ["RECORD_DTYPE", "SAMPLED_LINES", "RecordRing", "summary", "percentiles_ms", "CSV_FIELDS", "SHOWN",
           "MISS_CAUSES", "Image", "Panel", "miss_cause", "read_csv"]

MISS_CAUSES = ("late_wakeup", "warp_overran", "client_slack", "tracker", "other")
"""Why a refresh was missed (the ``miss_cause`` column; its code is the index, -1: not missed)."""
LATE_WAKEUP, WARP_OVERRAN, CLIENT_SLACK, TRACKER, OTHER = range(5)
_NAMED = {"shown": SHOWN, "miss_cause": MISS_CAUSES}

RECORD_DTYPE = np.dtype([
    ("refresh", "<i8"), ("vsync", "<i8"), ("shown", "<i1"), ("frame", "<i8"), ("pose_sample", "<i8"),
    ("photon_first", "<i8"), ("photon_last", "<i8"), ("p2p_mean", "<i8"), ("warp_start", "<i8"), ("warp_end", "<i8"),
    ("comp_time", "<i8"), ("miss_cause", "<i1"), ("predict_at", "<i8"), ("wake_target", "<i8"), ("wake", "<i8"),
    ("warped", "<i8"), ("warp_work", "<i8"), ("pose_read", "<i8"), ("served_until", "<i8"), ("budget", "<i8"),
    ("content_age", "<i8"), ("new", "<i1"), ("missed", "<i1"), ("faded", "<i1"), ("late_bands", "<i8"),
])
CSV_FIELDS = RECORD_DTYPE.names


def miss_cause(wake_target: int, wake: int, served_until: int, work: int, budget: int, pose_read: int) -> int:
    """Why a refresh missed, from its own timestamps (ns): the largest of its overruns:

    * the wake-up, ``wake - wake_target`` (allowed 0): ``client_slack`` when the loop was still
      serving a client past the wake target (``served_until > wake_target``), else ``late_wakeup``
      (the OS woke the loop late);
    * ``warp_overran``: the warp's own time (``work - pose_read``) over the ``budget`` it was
      woken with;
    * ``tracker``: the time the warp spent reading the pose (``pose_read``, allowed 0);

    ``other`` when none of them overran (a miss made elsewhere: a sink, a collection)."""
    late = wake - wake_target if wake >= 0 and wake_target >= 0 else 0
    parts = [(late, CLIENT_SLACK if served_until > wake_target >= 0 else LATE_WAKEUP),
             (work - max(pose_read, 0) - budget, WARP_OVERRAN), (pose_read, TRACKER)]
    amount, cause = max(parts, key=lambda p: p[0])
    return cause if amount > 0 else OTHER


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
            w.writerow([_cell(k, int(r[k])) for k in CSV_FIELDS])
        return out.getvalue()


def _cell(k: str, v: int) -> str | int:
    names = _NAMED.get(k)
    if names is None:
        return v
    return names[v] if 0 <= v < len(names) else ""


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """A daemon run's per-refresh CSV as columns: int64 arrays, ``shown`` and ``miss_cause`` as
    arrays of their names (``""``: not missed)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1:]
    out = {}
    for i, k in enumerate(head):
        col = [r[i] for r in body]
        out[k] = np.array(col, dtype=str) if k in _NAMED else np.array(col, dtype=np.int64)
    return out


def summary(rows: np.ndarray, lines: np.ndarray, counters: dict) -> dict:
    """The stats of ``rows`` (with their sampled lines) plus the daemon's counters.

    Keys: refreshes; ``shown`` (count of each of :data:`SHOWN`); missed (the repeats: every vsync
    whose image was not warped for it), ``miss_causes`` (cause -> count, summing to missed);
    new_frames, rewarped, no_frame (the counts of new, rewarp, none), faded (vsyncs showing a faded
    image, partly or wholly: black is the wholly faded ones);
    clients_dropped; wake_jitter_ms (wake - wake_target, refreshes that woke), warp_ms (warp_work
    of the warps that drew a client frame: idle clears are not warp times), pose_to_photon_ms
    (photon time of every sampled line showing a client frame - the pose sample of the image it
    showed), ``pose_to_photon_ms_by_shown`` (the same for new, rewarp and repeat rows apart),
    pose_to_first_photon_ms, content_age_ms, each p50, p99, max, mean; then the counters given."""
    codes = rows["shown"]
    counts = {name: int((codes == i).sum()) for i, name in enumerate(SHOWN)}
    causes = {name: int((rows["miss_cause"] == i).sum()) for i, name in enumerate(MISS_CAUSES)}
    with_frame = rows["frame"] >= 0
    woke = rows["wake"] >= 0
    by = {name: percentiles_ms(lines[with_frame & (codes == i)].ravel()) for i, name in ((NEW, "new"), (REWARP, "rewarp"), (REPEAT, "repeat"))}
    out = {
        "refreshes": int(len(rows)),
        "shown": counts,
        "missed": counts["repeat"],
        "miss_causes": causes,
        "new_frames": counts["new"],
        "rewarped": counts["rewarp"],
        "faded": int(rows["faded"].sum()),
        "no_frame": counts["none"],
        "clients_dropped": int(counters.get("clients_dropped", 0)),
        "wake_jitter_ms": percentiles_ms((rows["wake"] - rows["wake_target"])[woke]),
        "warp_ms": percentiles_ms(rows["warp_work"][rows["warped"] >= 0]),
        "pose_to_photon_ms": percentiles_ms(lines[with_frame].ravel()),
        "pose_to_photon_ms_by_shown": by,
        "pose_to_first_photon_ms": percentiles_ms((rows["photon_first"] - rows["pose_sample"])[with_frame]),
        "content_age_ms": percentiles_ms(rows["content_age"][with_frame & (rows["content_age"] >= 0)]),
    }
    for k, v in counters.items():
        out.setdefault(k, v)
    return out


def dumps(obj: dict) -> str:
    return json.dumps(obj, indent=2, sort_keys=False)
