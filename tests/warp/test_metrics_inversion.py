"""Metrics without priority inversion (issue 13, Build 8): a request thread of ``--metrics``
holds no lock the refresh loop needs (a request stuck in the middle of formatting /metrics does
not stop the loop counting and publishing), and under ``--realtime`` the HTTP request threads run
at ordinary priority. Each has its negative control: a metrics server whose loop side takes a
lock the request holds, and a daemon that raised its HTTP server's thread."""

from __future__ import annotations

import os
import socket
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from warp.daemon import metrics as M
from warp.daemon.records import SAMPLED_LINES

sys.path.insert(0, str(Path(__file__).resolve().parent))
from daemon_helpers import ServeProcess  # noqa: E402

ROW = {"refresh": 0, "shown": 0, "faded": 0, "miss_cause": -1, "warp_start": 1, "warp_end": 2, "warped": 0,
       "warp_work": 1_000_000, "wake": 5, "wake_target": 5, "frame": 0, "comp_time": 2_000_000}


def _loop(server: M.MetricsServer, refreshes: int) -> threading.Thread:
    """The loop's side, on a thread of its own: count and publish ``refreshes`` refreshes."""
    def run() -> None:
        for n in range(refreshes):
            server.refresh(dict(ROW, refresh=n), np.full(SAMPLED_LINES, 5_000_000, np.int64))
            server.publish(2_000_000, 1, 13_333_333, True, {})
    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


class _Locked(M.MetricsServer):
    """The control: a loop side that takes a lock the request thread holds while it formats
    (as prometheus-client's own metric objects, each with a lock, would)."""

    lock = threading.Lock()

    def publish(self, *args) -> None:
        with self.lock:
            super().publish(*args)


def _stuck_request(server: M.MetricsServer, monkeypatch, hold=None):
    """A /metrics request stopped in the middle of its formatting (after its first family): the
    request thread preempted at its worst moment. Returns (the thread, its result list, release)."""
    inside, release = threading.Event(), threading.Event()
    collect = M._Snapshot.collect

    def stuck(self):
        it = collect(self)
        yield next(it)
        if hold is not None:
            hold.acquire()
        inside.set()
        release.wait(30)
        if hold is not None:
            hold.release()
        yield from it

    monkeypatch.setattr(M._Snapshot, "collect", stuck)
    out: list[str] = []
    t = threading.Thread(target=lambda: out.append(urllib.request.urlopen(
        f"http://127.0.0.1:{server.port}/metrics", timeout=30).read().decode()), daemon=True)
    t.start()
    assert inside.wait(30), "the request never reached its formatting"
    return t, out, release


def test_a_stuck_request_does_not_hold_the_loop(monkeypatch):
    server = M.MetricsServer(port=0, period_ms=13.3)
    try:
        req, out, release = _stuck_request(server, monkeypatch)
        loop = _loop(server, 200)
        loop.join(30)
        assert not loop.is_alive(), "the loop waited for a request thread"
        assert server.snapshot["counts"]["refreshes"] == 200
        release.set()
        req.join(30)
        # the request formatted the one snapshot it took (before the loop's 200 refreshes)
        assert "warpd_refreshes_total 0.0" in out[0]
    finally:
        server.close()


def test_control_a_loop_side_lock_held_by_a_request_stops_the_loop(monkeypatch):
    server = _Locked(port=0, period_ms=13.3)
    try:
        req, out, release = _stuck_request(server, monkeypatch, hold=_Locked.lock)
        loop = _loop(server, 200)
        loop.join(1.0)                 # it cannot finish: the lock is held until released below
        assert loop.is_alive() and server.snapshot["counts"]["refreshes"] < 200
        release.set()
        loop.join(30)
        req.join(30)
        assert not loop.is_alive()
    finally:
        server.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tasks(pid: int) -> set[int]:
    return {int(t) for t in os.listdir(f"/proc/{pid}/task")}


def _policy(tid: int) -> int:
    """A thread's scheduling policy, without the reset-on-fork flag."""
    return os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK


def _policies(pid: int) -> set[int]:
    out = set()
    for t in _tasks(pid):
        try:
            out.add(_policy(t))
        except OSError:            # the thread ended meanwhile
            pass
    return out


def _request_thread_policy(tmp_path, prelude: str | None = None) -> tuple[int, set[int]]:
    """(the scheduling policy of a /metrics request thread, the policies of the daemon's other
    threads) of ``warpd serve --realtime --metrics``: a request held open (its headers not yet
    finished) keeps its thread alive while /proc is read."""
    port = _free_port()
    d = ServeProcess(tmp_path, "--realtime", "--metrics", f"127.0.0.1:{port}", "--set", "display.refresh_hz=30",
                     prelude=prelude).wait_ready()
    try:
        end = time.monotonic() + 30
        while time.monotonic() < end and os.SCHED_FIFO not in _policies(d.proc.pid):   # the loop raised
            time.sleep(0.05)
        before = _tasks(d.proc.pid)
        with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
            s.sendall(b"GET /metrics HTTP/1.1\r\nHost: x\r\n")     # no blank line: the thread waits for it
            new: set[int] = set()
            end = time.monotonic() + 30
            while not new and time.monotonic() < end:
                new = _tasks(d.proc.pid) - before
                time.sleep(0.01)
            assert new, "no request thread appeared"
            policy = _policy(new.pop())
            others = _policies(d.proc.pid)
    finally:
        d.stop()
    return policy, others


def test_request_threads_stay_ordinary_under_realtime(tmp_path):
    policy, others = _request_thread_policy(tmp_path)
    if os.SCHED_FIFO not in others:
        pytest.skip("this machine does not allow SCHED_FIFO (root or CAP_SYS_NICE): nothing to check")
    assert policy == os.SCHED_OTHER


def test_control_a_raised_http_server_makes_raised_request_threads(tmp_path):
    prelude = ("import os\nos.SCHED_RESET_ON_FORK = 0\nimport warp.daemon.metrics as m\n_init = m.MetricsServer.__init__\n"
               "def init(self, *a, **k):\n    _init(self, *a, **k)\n    self._thread.name = 'raised'\n"
               "m.MetricsServer.__init__ = init")
    policy, others = _request_thread_policy(tmp_path, prelude)
    if os.SCHED_FIFO not in others:
        pytest.skip("this machine does not allow SCHED_FIFO (root or CAP_SYS_NICE): nothing to check")
    assert policy == os.SCHED_FIFO
