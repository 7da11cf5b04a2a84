"""The emulated link as a process of its own: ``warpd serve --source ... --net-delay-ms MS``.

The daemon's refresh loop holds the interpreter lock through its GL calls (a warp is
milliseconds of it), so a link emulated on one of its threads releases late, by up to a warp.
The link therefore runs here, in a process of its own (``python -m warp.stream.relay``, started
once by :class:`Relay`): the daemon's network source connects to the stream server itself (so a
refused connection is said as before), hands that socket and one end of a socket pair to the
relay over its control socket, and speaks to the server through the pair.

Each direction is cut into messages by their wire header (:data:`warp.stream.wire.HEADER`); a
whole message is held by that direction's :class:`~warp.stream.link.Link` (delay, jitter, loss,
in order) and released as one. Only POSE messages going up and FRAME messages coming down are
ever lost (a lost handshake would only stall the connection until its timeout); each loss is one
byte on the status pipe (``p`` a pose, ``f`` a frame) for the daemon's counters. A header that is
not this protocol's (or promises more than the largest message) turns that direction into a
byte stream, still delayed, never lost: the endpoint that reads it rejects it and drops the
connection, as it would without the relay. When either side closes, what the relay holds for
the other side is delivered at its time, then both are closed; a new connection replaces the
one before, and the relay exits when the daemon closes the control socket.
"""

from __future__ import annotations

import argparse
import os
import select
import socket
import sys
import time

import numpy as np

from warp.stream import wire as W
from warp.stream.link import Link, LinkSpec

__all__ = ["Relay", "serve", "MAX_MESSAGE"]

MAX_MESSAGE = W.HEADER.size + 184 + W.MAX_FRAME_BYTES
"""The largest message of the protocol (a FRAME of :data:`~warp.stream.wire.MAX_FRAME_BYTES`)."""
READY = b"r"
"""What the relay sends on its control socket once it runs."""
HOLD_BYTES = 64 << 20
"""A direction stops reading while it holds this much for a peer that is not taking it."""


class _Direction:
    """Bytes from ``src`` to ``dst`` through ``link``; messages of ``lossy_type`` may be lost."""

    def __init__(self, src: socket.socket, dst: socket.socket, link: Link, lossy_type: int, tag: bytes) -> None:
        self.src, self.dst, self.link, self.lossy_type, self.tag = src, dst, link, lossy_type, tag
        self.buf = bytearray()
        self.out = bytearray()
        self.raw = False
        self.eof = False

    def feed(self, data: bytes, now_ns: int, status: int) -> None:
        self.buf += data
        while self.buf:
            if self.raw:
                self.link.send(now_ns, bytes(self.buf), lossy=False)
                self.buf.clear()
                return
            if len(self.buf) < W.HEADER.size:
                return
            magic, _, mtype, length = W.HEADER.unpack_from(self.buf)
            if magic != W.MAGIC or W.HEADER.size + length > MAX_MESSAGE:
                self.raw = True
                continue
            n = W.HEADER.size + length
            if len(self.buf) < n:
                return
            message = bytes(self.buf[:n])
            del self.buf[:n]
            if self.link.send(now_ns, message, lossy=mtype == self.lossy_type) is None:
                os.write(status, self.tag)

    def release(self, now_ns: int) -> None:
        for _, message in self.link.due(now_ns):
            self.out += message

    def flush(self) -> None:
        while self.out:
            try:
                n = self.dst.send(self.out)
            except (BlockingIOError, InterruptedError):
                return
            del self.out[:n]

    @property
    def done(self) -> bool:
        """Its source closed and everything it held has been passed on."""
        return self.eof and not self.buf and not len(self.link) and not self.out


class _Connection:
    """One relayed connection: the daemon's end and the server's, a :class:`_Direction` each way."""

    def __init__(self, client: socket.socket, server: socket.socket, up: LinkSpec, down: LinkSpec, rng) -> None:
        for s in (client, server):
            s.setblocking(False)
        self.socks = (client, server)
        self.ways = [_Direction(client, server, Link(up, rng), W.MessageType.POSE, b"p"),
                     _Direction(server, client, Link(down, rng), W.MessageType.FRAME, b"f")]

    @property
    def done(self) -> bool:
        return any(d.done for d in self.ways)

    def step(self, readable: list, status: int) -> None:
        now = time.monotonic_ns()
        for d in self.ways:
            if d.src in readable:
                data = d.src.recv(1 << 20)
                if data:
                    d.feed(data, now, status)
                else:
                    d.eof = True
            d.release(time.monotonic_ns())
            d.flush()

    def close(self) -> None:
        for d in self.ways:          # what was released before the end goes out if the peer takes it
            try:
                d.dst.setblocking(True)
                d.dst.settimeout(1.0)
                d.dst.sendall(d.out)
            except OSError:
                pass
        for s in self.socks:
            try:
                s.close()
            except OSError:
                pass


def serve(control: socket.socket, up: LinkSpec, down: LinkSpec, seed: int, status: int) -> None:
    """Relay each connection handed over on ``control`` (the newest replaces the one before)
    until ``control`` closes (see the module)."""
    rng = np.random.default_rng(seed)
    conn: _Connection | None = None
    try:
        while True:
            waits = [] if conn is None else [t for t in (d.link.next_release_ns() for d in conn.ways) if t is not None]
            timeout = None if not waits else max(0.0, (min(waits) - time.monotonic_ns()) / 1e9)
            readable = [control] + ([] if conn is None else [d.src for d in conn.ways if not d.eof and len(d.out) < HOLD_BYTES])
            writable = [] if conn is None else [d.dst for d in conn.ways if d.out]
            r, _, _ = select.select(readable, writable, [], timeout)
            if control in r:
                _, fds, _, _ = socket.recv_fds(control, 16, 2)
                if len(fds) != 2:       # the daemon closed the control socket: it is done
                    for fd in fds:
                        os.close(fd)
                    return
                if conn is not None:
                    conn.close()
                conn = _Connection(socket.socket(fileno=fds[0]), socket.socket(fileno=fds[1]), up, down, rng)
                continue
            if conn is not None:
                try:
                    conn.step(r, status)
                except OSError:
                    conn.close()
                    conn = None
                    continue
                if conn.done:
                    conn.close()
                    conn = None
    finally:
        if conn is not None:
            conn.close()


def _realtime(priority: int) -> None:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
    except (OSError, AttributeError):
        pass


class Relay:
    """The daemon's handle on its relay process: :meth:`attach` hands it a connected server
    socket and returns the end of a socket pair to speak through; :attr:`status` is the read end
    of its status pipe (one byte per lost message); :meth:`close` ends it."""

    def __init__(self, up: LinkSpec, down: LinkSpec, seed: int, realtime: bool) -> None:
        import subprocess

        self._control, theirs = socket.socketpair()
        self.status, status_w = os.pipe()
        args = [sys.executable, "-m", "warp.stream.relay", "--control-fd", str(theirs.fileno()), "--status-fd", str(status_w),
                "--seed", str(seed), "--up", f"{up.delay_ns},{up.jitter_ns},{up.loss!r}",
                "--down", f"{down.delay_ns},{down.jitter_ns},{down.loss!r}"] + (["--realtime"] if realtime else [])
        try:
            self.proc = subprocess.Popen(args, pass_fds=(theirs.fileno(), status_w), stdin=subprocess.DEVNULL)
        finally:
            theirs.close()
            os.close(status_w)
        os.set_blocking(self.status, False)
        self.ready = False

    def wait_ready(self, timeout_s: float) -> bool:
        """Whether the relay has started (it says so once, on the control socket), waiting at
        most ``timeout_s``: a connection made before it runs would spend its handshake's
        deadline on the relay's start-up."""
        if self.ready:
            return True
        r, _, _ = select.select([self._control], [], [], timeout_s)
        if r:
            self.ready = self._control.recv(1) == READY
        return self.ready

    def attach(self, server: socket.socket) -> socket.socket:
        """Relay ``server`` (connected; the caller's copy is closed): the daemon's end."""
        mine, theirs = socket.socketpair()
        try:
            socket.send_fds(self._control, [b"c"], [theirs.fileno(), server.fileno()])
        finally:
            theirs.close()
            server.close()
        return mine

    def close(self) -> None:
        self._control.close()
        try:
            self.proc.wait(timeout=5)
        except Exception:     # noqa: BLE001 - a relay that does not exit is killed
            self.proc.kill()
            self.proc.wait()
        os.close(self.status)


def _spec(text: str) -> LinkSpec:
    delay, jitter, loss = text.split(",")
    return LinkSpec(int(delay), int(jitter), float(loss))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m warp.stream.relay", description="the emulated link of warpd serve --source "
                                 "(started by the daemon, not by hand)")
    ap.add_argument("--control-fd", type=int, required=True)
    ap.add_argument("--status-fd", type=int, required=True)
    ap.add_argument("--up", type=_spec, required=True)
    ap.add_argument("--down", type=_spec, required=True)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--realtime", action="store_true")
    a = ap.parse_args(argv)
    if a.realtime:          # the network is not the daemon's machine: its releases come first
        _realtime(9)
    control = socket.socket(fileno=a.control_fd)
    control.sendall(READY)
    serve(control, a.up, a.down, a.seed, a.status_fd)
    return 0


if __name__ == "__main__":
    sys.exit(main())
