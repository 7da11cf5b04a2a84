"""A real ``warp.stream.server.StreamServer`` on a thread of the test process (its own EGL
context, a real TCP socket on loopback), and a raw client for hostile input."""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path

from warp.stream import wire as W

SIZE = ["display.width_px=64", "display.height_px=72"]


def key_file(tmp: Path, name: str = "stream.key", content: bytes = b"s" * 32) -> Path:
    p = Path(tmp) / name
    p.write_bytes(content)
    os.chmod(p, 0o600)
    return p


class ServerThread:
    """A StreamServer serving on a thread until :meth:`close`; ``lines`` is what it logged."""

    def __init__(self, key: bytes, **kw) -> None:
        self.key, self.kw = key, kw
        self.lines: list[str] = []
        self.server = None
        self.error = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="test-stream-server", daemon=True)

    def _run(self) -> None:
        from warp.context import create_context
        from warp.daemon import load_display
        from warp.stream.server import StreamServer

        ctx = create_context()
        try:
            self.server = StreamServer(ctx, load_display("dk2", SIZE), self.key, "127.0.0.1", 0, log=self.lines.append, **self.kw)
            self._ready.set()
            self.server.serve()
        except BaseException as err:  # noqa: BLE001 - reported by start()/close()
            self.error = err
            self._ready.set()
        finally:
            if self.server is not None:
                self.server.close()
            ctx.release()

    def start(self) -> "ServerThread":
        self._thread.start()
        assert self._ready.wait(60), "the stream server did not start"
        if self.error is not None:
            raise self.error
        return self

    @property
    def port(self) -> int:
        return self.server.port

    def wait_line(self, text: str, start: int = 0, timeout_s: float = 20.0) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for line in self.lines[start:]:
                if text in line:
                    return line
            time.sleep(0.01)
        raise AssertionError(f"no line with {text!r} in {self.lines[start:]}")

    def close(self) -> None:
        if self.server is not None:
            self.server.request_stop()
        self._thread.join(30)


def raw(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=10)
    return s


def read_message(s: socket.socket, allowed=frozenset(W.SIZES)):
    """One message from a blocking socket (None when the peer closed)."""
    head = b""
    while len(head) < 12:
        try:
            chunk = s.recv(12 - len(head))
        except ConnectionResetError:
            return None
        if not chunk:
            return None
        head += chunk
    mtype, length = W.check_header(head, allowed, "test")
    body = b""
    while len(body) < length:
        chunk = s.recv(length - len(body))
        if not chunk:
            return None
        body += chunk
    return mtype, W.parse(mtype, body, "test")


class ServerProcess:
    """``python -m warp stream-server --listen 127.0.0.1:0`` in its own process (as a user runs
    it: its GL renders then do not hold this process's interpreter lock), its stderr collected."""

    def __init__(self, key_path: Path, *args: str) -> None:
        import re
        import subprocess
        import sys

        sets = [x for s in SIZE for x in ("--set", s)]
        self.proc = subprocess.Popen([sys.executable, "-m", "warp", "stream-server", "--listen", "127.0.0.1:0", "--key", str(key_path),
                                      *sets, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=lambda: self.lines.extend(iter(self.proc.stderr.readline, "")), daemon=True)
        self._reader.start()
        end = time.monotonic() + 60
        self.port = None
        while self.port is None:
            assert time.monotonic() < end and self.proc.poll() is None, f"stream-server did not start: {self.lines}"
            for line in list(self.lines):
                if m := re.search(r"listening on 127\.0\.0\.1:(\d+)", line):
                    self.port = int(m.group(1))
            time.sleep(0.02)

    def close(self) -> int:
        import signal

        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(30)
        finally:
            self._reader.join(5)
