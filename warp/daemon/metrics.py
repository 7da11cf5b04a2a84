"""The daemon's live metrics over HTTP (a thread of its own, 127.0.0.1 by default):

* ``/metrics``: Prometheus text format (prometheus-client): counters of refreshes, missed,
  new, re-warped and faded frames, clients connected and dropped; histograms of warp time,
  wake-up jitter and pose-to-photon (seconds, Prometheus' base unit);
* ``/``: a page with a live frame-timing graph (warp/web/index.html), in the spirit of SteamVR's
  frame timing: each refresh's warp time against the compositor budget and the period, new
  frames vs re-warps, misses, and pose-to-photon;
* ``/frames.json``: the last :data:`GRAPH_REFRESHES` refreshes the page draws.
"""

from __future__ import annotations

import json
import threading
from collections import deque
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources

import numpy as np
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Counter, Histogram, generate_latest

from warp.errors import WarpError

__all__ = ["MetricsServer", "GRAPH_REFRESHES"]

GRAPH_REFRESHES = 300
_MS_BUCKETS = tuple(x / 1e3 for x in (0.05, 0.1, 0.25, 0.5, 1, 2, 3, 4, 5, 6, 8, 10, 13.3, 16.7, 20, 25, 30, 40, 50, 75, 100))


class MetricsServer:
    """Serves /metrics, / and /frames.json on ``host:port`` (port 0: any free one, see ``port``).
    ``refresh(row, p2p_ns)`` and the client hooks are called by the daemon's loop."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, period_ms: float = 0.0) -> None:
        self.registry = r = CollectorRegistry()
        self.refreshes = Counter("warpd_refreshes", "Refreshes of the virtual display", registry=r)
        self.missed = Counter("warpd_missed", "Refreshes whose warp ended after its deadline", registry=r)
        self.new_frames = Counter("warpd_new_frames", "Refreshes that showed a new client frame", registry=r)
        self.rewarped = Counter("warpd_rewarped", "Refreshes that re-warped the previous client frame", registry=r)
        self.faded = Counter("warpd_faded", "Refreshes faded for a frame older than the warp limit", registry=r)
        self.connected = Counter("warpd_clients_connected", "Client connections accepted", registry=r)
        self.dropped = Counter("warpd_clients_dropped", "Clients dropped for a protocol error", registry=r)
        self.warp = Histogram("warpd_warp_seconds", "Warp time of a refresh (start to GPU done)", buckets=_MS_BUCKETS, registry=r)
        self.jitter = Histogram("warpd_wake_jitter_seconds", "Wake-up later than the pacer asked", buckets=_MS_BUCKETS, registry=r)
        self.p2p = Histogram("warpd_pose_to_photon_seconds", "Pose sample to photon time, per sampled scanline", buckets=_MS_BUCKETS, registry=r)
        self.period_ms = float(period_ms)
        self._frames: deque = deque(maxlen=GRAPH_REFRESHES)
        self._lock = threading.Lock()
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
            self._http = ThreadingHTTPServer((host, port), Handler)
        except OSError as err:
            raise WarpError(f"--metrics {host}:{port}", err.strerror or str(err)) from None
        self._http.daemon_threads = True
        self.host, self.port = self._http.server_address[:2]
        self._thread = threading.Thread(target=self._http.serve_forever, name="m2p-warpd-metrics", daemon=True)
        self._thread.start()

    def refresh(self, row: dict, p2p_ns: np.ndarray) -> None:
        self.refreshes.inc()
        if row["missed"]:
            self.missed.inc()
        if row["frame"] >= 0:
            (self.new_frames if row["new"] else self.rewarped).inc()
        if row["faded"]:
            self.faded.inc()
        warp_ms = (row["warp_end"] - row["warp_start"]) / 1e6
        self.warp.observe(warp_ms / 1e3)
        self.jitter.observe(max(0, row["wake"] - row["wake_target"]) / 1e9)
        for v in p2p_ns:
            self.p2p.observe(float(v) / 1e9)
        with self._lock:
            self._frames.append((row["refresh"], round(warp_ms, 4), round(row["comp_time"] / 1e6, 4), int(row["new"]),
                                 int(row["missed"]), int(row["frame"] >= 0), round(float(np.mean(p2p_ns)) / 1e6, 4)))

    def client_connected(self) -> None:
        self.connected.inc()

    def client_dropped(self) -> None:
        self.dropped.inc()

    def frames_json(self) -> str:
        with self._lock:
            frames = list(self._frames)
        keys = ("refresh", "warp_ms", "budget_ms", "new", "missed", "shown", "pose_to_photon_ms")
        return json.dumps({"period_ms": self.period_ms, "fields": keys, "frames": frames})

    def close(self) -> None:
        self._http.shutdown()
        self._http.server_close()
        self._thread.join(5)
