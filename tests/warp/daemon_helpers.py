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

    def __init__(self, tmp: Path, *args: str, frames: int | None = None, sock: Path | None = None) -> None:
        self.tmp = Path(tmp)
        self.tmp.mkdir(parents=True, exist_ok=True)
        self.sock = Path(sock) if sock is not None else self.tmp / "run" / "warpd.sock"
        self.stats_path = self.tmp / "stats.json"
        cmd = [sys.executable, "-m", "warp", "serve", "--socket", str(self.sock), "--stats-out", str(self.stats_path), *SMALL, *args]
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
