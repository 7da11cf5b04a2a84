"""The daemon's live metrics over HTTP (a thread of its own, 127.0.0.1 by default):

* ``/metrics``: Prometheus text format (prometheus-client's exposition): counters of refreshes,
  missed (and ``warpd_miss_causes_total{cause}``), what the panel showed
  (``warpd_shown_total{shown}``; ``warpd_new_frames``, ``warpd_rewarped``, ``warpd_no_frame``
  are its new, rewarp, none; ``warpd_faded``: vsyncs showing a faded image), clients connected (sessions that said
  HELLO: a ``warpd stats`` query is not a client) and dropped, tracker-stale refreshes; gauges of
  the compositor budget, the period, the clients connected now and whether the warp fits;
  histograms of warp time, wake-up jitter, pose-to-photon and content age (seconds, Prometheus'
  base unit); with ``--source``, a histogram per streamed frame of each of ALVR's stages
  (``warpd_stream_game_seconds``, ``_encoder_``, ``_network_``, ``_decode_``,
  ``_decoder_queue_``) and counters of the stream (``warpd_stream_connects``, ``_drops``,
  ``_frames_received``, ``_frames_lost``, ``_poses_lost``);
* ``/``: a page with a live frame-timing graph (warp/web/index.html);
* ``/frames.json``: the last :data:`GRAPH_REFRESHES` refreshes the page draws.

No priority inversion: the refresh loop counts into plain arrays it alone writes and, once a
refresh, publishes an immutable snapshot by one reference assignment; request threads read only
snapshots and take no lock the loop takes (prometheus-client's own metric objects, each with a
lock, are not used). The HTTP threads run at ordinary priority (``warpd serve --realtime`` raises
only the loop and the tracker).
"""

from __future__ import annotations

import json
import threading
from collections import deque
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources

import numpy as np
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily

from warp.daemon.records import MISS_CAUSES, SHOWN
from warp.errors import WarpError
from warp.daemon.stages import STAGES

__all__ = ["MetricsServer", "GRAPH_REFRESHES", "METRICS_THREAD_NAME"]

GRAPH_REFRESHES = 300
METRICS_THREAD_NAME = "m2p-warpd-metrics"
_MS_BUCKETS = tuple(x / 1e3 for x in (0.05, 0.1, 0.25, 0.5, 1, 2, 3, 4, 5, 6, 8, 10, 13.3, 16.7, 20, 25, 30, 40, 50, 75, 100))
_BOUNDS_NS = np.array([round(b * 1e9) for b in _MS_BUCKETS], np.int64)
_FRAME_KEYS = ("refresh", "warp_ms", "budget_ms", "new", "missed", "shown", "pose_to_photon_ms", "kind")
_COUNTERS = {  # snapshot key -> (name, help)
    "refreshes": ("warpd_refreshes", "Vsyncs of the virtual display, each accounted for what it showed"),
    "missed": ("warpd_missed", "Vsyncs that repeated an image (no image warped for them was ready)"),
    "new": ("warpd_new_frames", "Vsyncs that showed a new client frame"),
    "rewarp": ("warpd_rewarped", "Vsyncs that showed the previous client frame re-warped"),
    "faded": ("warpd_faded", "Vsyncs that showed a client frame faded (partly or wholly) past the warp age limit"),
    "none": ("warpd_no_frame", "Vsyncs with no client frame yet (a clear)"),
    "clients_connected": ("warpd_clients_connected", "Client sessions opened (HELLO; stats queries are not clients)"),
    "clients_dropped": ("warpd_clients_dropped", "Clients dropped for a protocol error"),
    "tracker_stale_refreshes": ("warpd_tracker_stale_refreshes", "Refreshes whose pose came from a stale tracker"),
}


_STREAM_COUNTERS = {
    "connects": "Stream connections authenticated",
    "drops": "Stream connections dropped for an error (protocol, key, stall)",
    "frames_received": "Streamed frames received",
    "frames_lost": "Streamed frames lost on the emulated link",
    "poses_lost": "Poses lost on the emulated link",
}


class _Hist:
    """A histogram the loop alone writes: bucket counts (last: +Inf) and the sum, ns."""

    __slots__ = ("counts", "sum_ns")

    def __init__(self) -> None:
        self.counts = np.zeros(len(_BOUNDS_NS) + 1, np.int64)
        self.sum_ns = 0

    def observe_ns(self, values) -> None:
        v = np.asarray(values, dtype=np.int64).ravel()
        if v.size:
            self.counts += np.bincount(np.searchsorted(_BOUNDS_NS, v, side="left"), minlength=len(self.counts))
            self.sum_ns += int(v.sum())

    def frozen(self) -> tuple[tuple[int, ...], float]:
        return tuple(int(c) for c in np.cumsum(self.counts)), self.sum_ns / 1e9


def _family(name: str, doc: str, frozen: tuple[tuple[int, ...], float]) -> HistogramMetricFamily:
    cum, total = frozen
    buckets = [(repr(b), cum[i]) for i, b in enumerate(_MS_BUCKETS)] + [("+Inf", cum[-1])]
    return HistogramMetricFamily(name, doc, buckets=buckets, sum_value=total)


class _Snapshot:
    """The collector prometheus-client calls from a request thread: it reads the published
    snapshot (a dict nothing writes after publication)."""

    def __init__(self, server: "MetricsServer") -> None:
        self.server = server

    def collect(self):
        s = self.server.snapshot
        for key, (name, doc) in _COUNTERS.items():
            yield CounterMetricFamily(name, doc, value=s["counts"].get(key, 0))
        shown = CounterMetricFamily("warpd_shown", "Vsyncs by what the panel showed", labels=["shown"])
        for k in SHOWN:
            shown.add_metric([k], s["counts"].get(k, 0))
        yield shown
        causes = CounterMetricFamily("warpd_miss_causes", "Missed vsyncs by cause", labels=["cause"])
        for k in MISS_CAUSES:
            causes.add_metric([k], s["causes"].get(k, 0))
        yield causes
        yield GaugeMetricFamily("warpd_compositor_budget_seconds", "The compositor time the pacer budgets now", value=s["budget_s"])
        yield GaugeMetricFamily("warpd_period_seconds", "The display's refresh period", value=s["period_s"])
        yield GaugeMetricFamily("warpd_clients", "Client sessions connected now", value=s["clients"])
        yield GaugeMetricFamily("warpd_feasible", "1 while the warp fits its slot (p99 + margin), else 0", value=s["feasible"])
        yield _family("warpd_warp_seconds", "Warp time of a refresh (start to GPU done)", s["warp"])
        yield _family("warpd_wake_jitter_seconds", "Wake-up later than the pacer asked", s["jitter"])
        yield _family("warpd_pose_to_photon_seconds", "Pose sample to photon time, per sampled scanline showing a client frame", s["p2p"])
        yield _family("warpd_content_age_seconds", "First scanline's photon time - the shown frame's start (streamed: its pose sent up)", s["age"])
        if s["stream_counts"] is not None:
            for stage, frozen in zip(STAGES, s["stages"]):
                name = stage.removesuffix("_ms")
                yield _family(f"warpd_stream_{name}_seconds", f"ALVR's {name} stage of each streamed frame taken (docs/streaming.md)", frozen)
            for key, doc in _STREAM_COUNTERS.items():
                yield CounterMetricFamily(f"warpd_stream_{key}", doc, value=s["stream_counts"].get(key, 0))


class _Server(ThreadingHTTPServer):
    """Its request threads are named after the metrics thread, so that ``--realtime`` (which
    raises the daemon's other threads) leaves them ordinary even if one exists at that moment."""

    def process_request(self, request, client_address) -> None:
        t = threading.Thread(target=self.process_request_thread, args=(request, client_address),
                             name=f"{METRICS_THREAD_NAME}-request", daemon=True)
        t.start()


class MetricsServer:
    """Serves /metrics, / and /frames.json on ``host:port`` (port 0: any free one, see ``port``).
    The loop calls :meth:`refresh` once a vsync and :meth:`publish` once a refresh."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, period_ms: float = 0.0) -> None:
        self.period_ms = float(period_ms)
        self._counts = {k: 0 for k in (*_COUNTERS, *SHOWN)}
        self._causes = {k: 0 for k in MISS_CAUSES}
        self._warp, self._jitter, self._p2p, self._age = _Hist(), _Hist(), _Hist(), _Hist()
        self._stages = [_Hist() for _ in STAGES]
        self._stream_counts: dict | None = None
        self._stream_rows: deque = deque(maxlen=GRAPH_REFRESHES)
        self._frames: deque = deque(maxlen=GRAPH_REFRESHES)
        self.snapshot: dict = {}
        self.publish(0, 0, 0, True, {})
        self.registry = CollectorRegistry()
        self.registry.register(_Snapshot(self))
        page = resources.files("warp").joinpath("web", "index.html").read_bytes()
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:  # noqa: N802 - http.server's name
                path = self.path.split("?", 1)[0]
                if path == "/metrics":
                    self._reply(200, CONTENT_TYPE_LATEST, generate_latest(server.registry))
                elif path in ("/", "/index.html"):
                    self._reply(200, "text/html; charset=utf-8", page)
                elif path == "/frames.json":
                    self._reply(200, "application/json", server.frames_json().encode())
                else:
                    self._reply(404, "text/plain", b"not found\n")

            def _reply(self, code: int, ctype: str, body: bytes) -> None:
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args: object) -> None:
                pass

        try:
            self._http = _Server((host, port), Handler)
        except OSError as err:
            raise WarpError(f"--metrics {host}:{port}", err.strerror or str(err)) from None
        self._http.daemon_threads = True
        self.host, self.port = self._http.server_address[:2]
        self._thread = threading.Thread(target=self._http.serve_forever, name=METRICS_THREAD_NAME, daemon=True)
        self._thread.start()

    # -- the loop's side (one thread) ------------------------------------------------------------------
    def refresh(self, row: dict, p2p_ns: np.ndarray) -> None:
        """Count one vsync's record (``row``: a records.py row, ``p2p_ns``: its sampled lines)."""
        c = self._counts
        c["refreshes"] += 1
        shown = SHOWN[row["shown"]]
        c[shown] += 1
        if row["faded"]:
            c["faded"] += 1
        if shown == "repeat":
            c["missed"] += 1
            self._causes[MISS_CAUSES[row["miss_cause"]]] += 1
        if row["warp_start"] >= 0 and row.get("warped", -1) >= 0:
            self._warp.observe_ns([row["warp_work"]])
        if row["wake"] >= 0:
            self._jitter.observe_ns([max(0, row["wake"] - row["wake_target"])])
        if row["frame"] >= 0:
            self._p2p.observe_ns(p2p_ns)
            if row.get("content_age", -1) >= 0:
                self._age.observe_ns([row["content_age"]])
        warp_ms = (row["warp_end"] - row["warp_start"]) / 1e6 if row["warp_start"] >= 0 else 0.0
        self._frames.append((row["refresh"], round(warp_ms, 4), round(row["comp_time"] / 1e6, 4), int(shown == "new"),
                             int(shown == "repeat"), int(row["frame"] >= 0), round(float(np.mean(p2p_ns)) / 1e6, 4), shown))

    def stream_frame(self, times_ns: tuple[int, ...]) -> None:
        """Count one streamed frame's stage times (warp.daemon.stages.STAGES, ns)."""
        for h, t in zip(self._stages, times_ns):
            h.observe_ns([max(0, int(t))])
        self._stream_rows.append(tuple(round(t / 1e6, 4) for t in times_ns))

    def stream_counts(self, counts: dict) -> None:
        """The stream's counters (warp.stream.source.NetworkSource.counters), published next."""
        self._stream_counts = {k: int(counts.get(k, 0)) for k in _STREAM_COUNTERS}

    def publish(self, budget_ns: int, clients: int, period_ns: float, feasible: bool, counters: dict) -> None:
        """Publish what was counted so far (one reference assignment; request threads read it)."""
        for k in ("clients_connected", "clients_dropped", "tracker_stale_refreshes"):
            self._counts[k] = int(counters.get(k, 0))
        self.snapshot = {
            "counts": dict(self._counts), "causes": dict(self._causes), "budget_s": budget_ns / 1e9,
            "period_s": (period_ns or self.period_ms * 1e6) / 1e9, "clients": int(clients), "feasible": int(bool(feasible)),
            "warp": self._warp.frozen(), "jitter": self._jitter.frozen(), "p2p": self._p2p.frozen(), "age": self._age.frozen(),
            "stages": [h.frozen() for h in self._stages], "stream_counts": self._stream_counts,
            "stream": tuple(self._stream_rows), "frames": tuple(self._frames),
        }

    # kept for the client service's calls (counted from the daemon's counters at publish)
    def client_connected(self) -> None:
        pass

    def client_dropped(self) -> None:
        pass

    # -- request threads ---------------------------------------------------------------------------
    def frames_json(self) -> str:
        out = {"period_ms": self.period_ms, "fields": _FRAME_KEYS, "frames": self.snapshot["frames"]}
        if self.snapshot["stream_counts"] is not None:   # streamed frames: ALVR's stages (ms), one row a frame
            out["stream_fields"] = STAGES
            out["stream"] = self.snapshot["stream"]
        return json.dumps(out)

    def close(self) -> None:
        self._http.shutdown()
        self._http.server_close()
        self._thread.join(5)
