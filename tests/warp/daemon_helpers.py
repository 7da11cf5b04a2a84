"""Running a real ``warpd serve`` process for the daemon tests, and a minimal client of it."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from warp.client import WarpClient, eye_views

# the client's first eye_views imports scipy's Rotation: seconds on a loaded machine, during which
# a short daemon run would end before the first frame; import it with the tests instead
from scipy.spatial.transform import Rotation  # noqa: E402,F401

SMALL = ["--set", "display.width_px=64", "--set", "display.height_px=72"]


class ServeProcess:
    """``python -m warp serve`` with a private socket and stats file under ``tmp``."""

    def __init__(self, tmp: Path, *args: str, frames: int | None = None, sock: Path | None = None,
                 prelude: str | None = None) -> None:
        """``prelude``: Python run in the daemon's process before ``warpd serve`` (a test's patch)."""
        self.tmp = Path(tmp)
        self.tmp.mkdir(parents=True, exist_ok=True)
        self.sock = Path(sock) if sock is not None else self.tmp / "run" / "warpd.sock"
        self.stats_path = self.tmp / "stats.json"
        entry = ["-m", "warp"] if prelude is None else \
            ["-c", f"{prelude}\nimport sys\nfrom warp.cli import main\nsys.exit(main(sys.argv[1:]))"]
        cmd = [sys.executable, *entry, "serve", "--socket", str(self.sock), "--stats-out", str(self.stats_path), *SMALL, *args]
        if frames is not None:
            cmd += ["--frames", str(frames)]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.stderr = ""

    def wait_ready(self, timeout_s: float = 60.0) -> "ServeProcess":
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise AssertionError(f"warpd serve exited early: {self.proc.stderr.read()}")
            if self.sock.exists():
                s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                try:
                    s.connect(str(self.sock))
                    return self
                except OSError:
                    pass
                finally:
                    s.close()
            time.sleep(0.05)
        raise AssertionError("warpd serve did not start")

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 60.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.wait(timeout_s)

    def wait(self, timeout_s: float = 60.0) -> int:
        try:
            _, self.stderr = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, self.stderr = self.proc.communicate()
            raise AssertionError(f"warpd serve did not stop: {self.stderr}")
        return self.proc.returncode

    def stats(self) -> dict:
        return json.loads(self.stats_path.read_text())

    def records(self) -> dict[str, np.ndarray]:
        from warp.daemon.records import read_csv

        return read_csv(self.stats_path.with_suffix(".csv"))


def fd_count(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


def submit_frames(client: WarpClient, count: int, *, fill: int = 128) -> int:
    """``count`` frames of a flat grey image at the predicted pose; returns how many were ended."""
    done = 0
    for _ in range(count):
        state = client.wait_frame()
        head = client.locate(state.predictedDisplayTime)
        views = eye_views(head, client.fov)
        i = client.acquire()
        client.color(i)[...] = fill
        client.color(i)[..., 3] = 255
        client.release(i)
        client.end_frame(state, i, views)
        done += 1
    return done


def max_vsync_gap_ms(records: dict[str, np.ndarray]) -> float:
    v = records["vsync"]
    return float(np.diff(v).max() / 1e6) if len(v) > 1 else 0.0


class InProcessDaemon:
    """A real :class:`warp.daemon.Daemon` on a thread of this process (its own EGL context, the
    synthetic tracker, a real socket), so a test can reach into it: ``prepare(daemon)`` runs before
    ``run()`` (to patch it), ``metrics=True`` serves /metrics on a free port.

    ``display``: a loaded display (default: a DK2 with ``sets``, 64 x 72 px per eye without);
    ``tracker``: a spec started as ``warpd serve`` does and stopped after the run, or a running
    tracker (a driver on a fake bus) the caller stops; ``sink``, ``latency_test``: the Daemon's.
    After the run, ``policy`` is the daemon thread's scheduling policy."""

    def __init__(self, tmp: Path, *, frames: int, sets: list[str] | None = None, metrics: bool = False, prepare=None,
                 tracker="synthetic", display=None, sink=None, latency_test=None, **options) -> None:
        import threading

        from warp.daemon import ServeOptions, load_display

        self.sock = Path(tmp) / "run" / "warpd.sock"
        self.stats_path = Path(tmp) / "stats.json"
        self.display = display if display is not None else \
            load_display("dk2", sets if sets is not None else ["display.width_px=64", "display.height_px=72"])
        self.options = ServeOptions(self.sock, frames=frames, stats_out=self.stats_path, **options)
        self.metrics = None
        if metrics:
            from warp.daemon.metrics import MetricsServer

            self.metrics = MetricsServer("127.0.0.1", 0, period_ms=self.display.period_ns / 1e6)
        self.tracker_spec = tracker
        self.sink, self.latency_test = sink, latency_test
        self.prepare, self.daemon, self.result, self.error, self.policy = prepare, None, None, None, None
        self.lines: list[str] = []
        self.options.log = self.lines.append
        self._thread = threading.Thread(target=self._serve, name="test-daemon")

    def _serve(self) -> None:
        from warp.context import create_context
        from warp.daemon import Daemon
        from warp.daemon_cli import _start_tracker

        ctx = create_context()
        tracker, owned = None, isinstance(self.tracker_spec, str)
        try:
            # a spec is started as `warpd serve` does; a running tracker is the caller's
            tracker = _start_tracker(self.tracker_spec, realtime=False)[0] if owned else self.tracker_spec
            self.daemon = Daemon(ctx, self.display, tracker, self.options, sink=self.sink, metrics=self.metrics,
                                 latency_test=self.latency_test)
            if self.prepare is not None:
                self.prepare(self.daemon)
            self.result = self.daemon.run()
            self.policy = os.sched_getscheduler(0)
        except BaseException as err:  # noqa: BLE001 - reported by join()
            self.error = err
        finally:
            if owned and tracker is not None:
                tracker.stop()
            ctx.release()

    def start(self, timeout_s: float = 60.0) -> "InProcessDaemon":
        self._thread.start()
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not any(line.startswith("warpd: serving") for line in self.lines):
            if self.error is not None or not self._thread.is_alive():
                raise AssertionError(f"the daemon did not start: {self.error!r}")
            time.sleep(0.02)
        return self

    def wait_for(self, ready, timeout_s: float = 60.0) -> bool:
        """Poll ``ready(daemon)`` every 10 ms: True once it holds, False when the daemon's thread
        ends or ``timeout_s`` passes first."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and self._thread.is_alive():
            if self.daemon is not None and ready(self.daemon):
                return True
            time.sleep(0.01)
        return False

    def stop_when(self, done, timeout_s: float = 60.0, join_s: float = 120.0) -> dict:
        """Stop the daemon once ``done(daemon)`` holds, or after ``timeout_s`` (the test's own
        checks then say what did not happen); its stats, as :meth:`join`."""
        self.wait_for(done, timeout_s)
        if self._thread.is_alive() and self.daemon is not None:
            self.daemon.request_stop("test")
        return self.join(join_s)

    def join(self, timeout_s: float = 120.0) -> dict:
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            self.daemon.request_stop("test timeout")
            self._thread.join(30)
            raise AssertionError("the daemon did not finish its refreshes")
        if self.error is not None:
            raise self.error
        return self.result

    def records(self) -> dict[str, np.ndarray]:
        from warp.daemon.records import read_csv

        return read_csv(self.stats_path.with_suffix(".csv"))

    def close(self) -> None:
        if self.metrics is not None:
            self.metrics.close()


CLIENT_SCRIPT = r"""
import json, sys, time
from warp.client import WarpClient, eye_views
sock, frames, work_ms = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
out = []
with WarpClient.connect(sock, name="paced") as c:
    fov = c.fov
    for k in range(frames):
        called = time.monotonic_ns()
        state = c.wait_frame()
        woke = time.monotonic_ns()
        head = c.locate(state.predictedDisplayTime)
        i = c.acquire()
        end = woke + int(work_ms * 1e6)          # known work: the frame's time from waking
        while time.monotonic_ns() < end:
            time.sleep(max(0.0, (end - time.monotonic_ns()) * 1e-9))
        c.release(i)
        sending = time.monotonic_ns()
        c.end_frame(state, i, eye_views(head, fov))
        done = time.monotonic_ns()                # its frame delivered: END_FRAME answered
        out.append((state.predictedDisplayTime - state.wakeTime, woke - state.wakeTime, done - woke, called, state.wakeTime,
                    sending - woke))
print(json.dumps(out))
"""


def run_client(sock: Path, frames: int, work_ms: float, timeout_s: float = 120.0) -> list[tuple[int, ...]]:
    """A client process through warp/client.py whose frames each take ``work_ms`` from its wake-up;
    returns (predictedDisplayTime - wakeTime, woke - wakeTime, its frame time: woke to END_FRAME
    answered, including its calls to the daemon, when it called WAIT_FRAME, wakeTime, woke to
    END_FRAME about to be sent) per frame, ns (the monotonic clock, which the daemon's records
    use too)."""
    p = subprocess.run([sys.executable, "-c", CLIENT_SCRIPT, str(sock), str(frames), str(work_ms)], capture_output=True, text=True, timeout=timeout_s)
    if p.returncode != 0:
        raise AssertionError(f"client failed: {p.stderr[-2000:]}")
    return [tuple(x) for x in json.loads(p.stdout)]
