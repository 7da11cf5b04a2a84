"""``warpd stream-server``: renders the test scene (warp/scene.py, the demo client's) at each
pose a daemon sends up, encodes it (warp.codec) and sends it down with its render pose and
timestamps.

One thread, non-blocking sockets: any number of connections may be authenticating at once
(each within :data:`AUTH_TIMEOUT_NS`); the newest authenticated one is the one rendered for (a
newer one replaces it, with a line saying so). Poses are rendered newest first: poses that
arrived while a frame was being made are skipped. A peer that breaks the protocol or fails the
key is dropped with one line on stderr and an ERROR message; it got no frame.
"""

from __future__ import annotations

import selectors
import socket
import time
from collections.abc import Callable

import numpy as np

from devices.errors import M2PError
from devices.pose import Pose
from warp.codec import Encoder
from warp.errors import WarpError
from warp.eye import eye_pose
from warp.stream import wire as W
from warp.stream.auth import ServerHandshake
from warp.stream.channel import MESSAGE_TIMEOUT_NS, Channel

__all__ = ["StreamServer", "AUTH_TIMEOUT_NS", "parse_address"]

AUTH_TIMEOUT_NS = 2_000_000_000
"""A connection must have proved it holds the key within this long of being accepted (ns)."""
MAX_PENDING = 16
"""Connections authenticating at once; more are refused at accept."""


def parse_address(text: str, where: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """'HOST:PORT' (or ':PORT') → (host, port); port 0 means any free port (listening only)."""
    host, sep, port = text.rpartition(":")
    host = (host or default_host).strip("[]")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise WarpError(where, f"expected HOST:PORT (e.g. 127.0.0.1:9400), got {text!r}")
    return host, int(port)


class _Peer:
    def __init__(self, ch: Channel, accepted_ns: int, key: bytes) -> None:
        self.ch, self.accepted_ns = ch, accepted_ns
        self.hs = ServerHandshake(key, ch.peer)
        self.pose: tuple[W.PoseMessage, int] | None = None     # newest pose and when it arrived
        self.want_key = True

    @property
    def allowed(self) -> set[int]:
        if not self.hs.done:
            return {self.hs.expect}
        return {W.MessageType.POSE}


class StreamServer:
    """Serve frames to authenticated daemons. ``display`` (warp.daemon.headset.VirtualDisplay)
    gives the per-eye size, field of view and refresh (the encoder's rate)."""

    def __init__(self, ctx, display, key: bytes, host: str, port: int, *, bitrate_mbps: float = 30.0, slices: int = 1,
                 log: Callable[[str], None] | None = None, now: Callable[[], int] = time.monotonic_ns,
                 auth_timeout_ns: int = AUTH_TIMEOUT_NS, message_timeout_ns: int = MESSAGE_TIMEOUT_NS) -> None:
        from warp.scene import Scene

        spec = display.spec
        self.w, self.h, self.fov = spec.width_px, spec.height_px, spec.fov
        self.display, self.key, self.now, self._log = display, key, now, log or (lambda s: None)
        self.bitrate_mbps, self.slices = bitrate_mbps, slices
        self.auth_timeout_ns, self.message_timeout_ns = int(auth_timeout_ns), int(message_timeout_ns)
        self._encoder_args = dict(bitrate_mbps=bitrate_mbps, slices=slices, rate_hz=float(display.refresh_hz), clock=now)
        self.coded_h = self.h + self.h % 2          # 4:2:0 needs an even height: an odd one gets its last row twice
        Encoder(2 * self.w, self.coded_h, **self._encoder_args)      # bad options fail before listening
        try:
            self.sock = socket.create_server((host, port), family=socket.AF_INET6 if ":" in host else socket.AF_INET, backlog=8)
        except OSError as err:
            raise WarpError(f"--listen {host}:{port}", f"cannot listen: {err.strerror}") from None
        self.sock.setblocking(False)
        self.host, self.port = self.sock.getsockname()[:2]
        self.scene = Scene(ctx)
        self._sel = selectors.DefaultSelector()
        self._sel.register(self.sock, selectors.EVENT_READ, None)
        self.peers: dict[int, _Peer] = {}
        self.active: _Peer | None = None
        self.encoder: Encoder | None = None
        self.frames_sent = 0
        self.refused = 0
        self.errors: list[str] = []
        self._next_frame = 1
        self._stop = False

    def request_stop(self) -> None:
        self._stop = True

    def close(self) -> None:
        for p in list(self.peers.values()):
            p.ch.close()
        self.peers.clear()
        try:
            self._sel.close()
        except (OSError, ValueError):
            pass
        self.sock.close()
        self.scene.release()

    # -- connections -----------------------------------------------------------------------------
    def _drop(self, p: _Peer, err: M2PError | None) -> None:
        if err is not None:
            line = err.line()
            self.refused += 1
            if len(self.errors) < 20:
                self.errors.append(line)
            self._log(f"warpd stream-server: dropped {line}")
            p.ch.close_after(W.pack_error(2 if "key" in line else 1, line))
        elif p.hs.done:
            self._log(f"warpd stream-server: {p.ch.peer} left")
        try:
            self._sel.unregister(p.ch.sock)
        except (KeyError, ValueError):
            pass
        for k, v in list(self.peers.items()):
            if v is p:
                del self.peers[k]
        if self.active is p:
            self.active = None
        p.ch.close()

    def _accept(self) -> None:
        while True:
            try:
                s, addr = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            peer = f"peer {addr[0]}:{addr[1]}"
            if len(self.peers) >= MAX_PENDING:
                self._log(f"warpd stream-server: refused {peer}: {MAX_PENDING} connections already")
                s.close()
                continue
            p = _Peer(Channel(s, peer, message_timeout_ns=self.message_timeout_ns), self.now(), self.key)
            self.peers[s.fileno()] = p
            self._sel.register(s, selectors.EVENT_READ, p)

    def _read(self, p: _Peer) -> None:
        try:
            while True:
                m = p.ch.read(p.allowed, self.now())
                if m is None:
                    return
                mtype, body = m
                if mtype == W.MessageType.CHALLENGE:
                    p.ch.send(W.pack(W.MessageType.SERVER_PROOF, p.hs.on_challenge(body)))
                elif mtype == W.MessageType.CLIENT_PROOF:
                    p.hs.on_client_proof(body)
                    p.ch.send(W.pack(W.MessageType.AUTH_OK, b""))
                    if self.active is not None:
                        self._log(f"warpd stream-server: {p.ch.peer} replaces {self.active.ch.peer}")
                        self._drop(self.active, None)
                    self.active = p
                    self.encoder = Encoder(2 * self.w, self.coded_h, **self._encoder_args)   # a new stream starts with a keyframe
                    self._log(f"warpd stream-server: {p.ch.peer} authenticated")
                elif mtype == W.MessageType.POSE:
                    p.pose = (body, self.now())
                    p.want_key |= bool(body.flags & W.FLAG_WANT_KEYFRAME)
        except M2PError as err:
            self._drop(p, err)
        except ConnectionError:
            self._drop(p, None)

    def _deadlines(self) -> None:
        now = self.now()
        for p in list(self.peers.values()):
            try:
                if not p.hs.done and now - p.accepted_ns > self.auth_timeout_ns:
                    raise W.StreamError(f"{p.ch.peer}: auth", f"did not authenticate within {self.auth_timeout_ns / 1e9:g} s")
                p.ch.check_deadline(now)
            except M2PError as err:
                self._drop(p, err)

    # -- frames ----------------------------------------------------------------------------------
    def _render(self, pose: Pose) -> np.ndarray:
        """Both eyes at ``pose`` (world from head), side by side: (h, 2w, 4) RGBA."""
        eyes = [self.scene.render(eye_pose(pose, e), self.fov, self.w, self.h, depth=False).color for e in range(2)]
        image = np.concatenate(eyes, axis=1)
        return np.concatenate([image, image[-1:]], axis=0) if self.coded_h != self.h else image

    def _frame_for(self, p: _Peer) -> None:
        m, received = p.pose
        p.pose = None
        pose = Pose(m.orientation, m.position)
        r0 = self.now()
        image = self._render(pose)
        r1 = self.now()
        enc = self.encoder.encode(image, keyframe=p.want_key)
        p.want_key = False
        f = self.fov
        msg = W.FrameMessage(self._next_frame, m.pose_id, m.sampled_client, m.sent_client, m.target_client, m.orientation,
                             m.position, (f.left, f.right, f.up, f.down), received, r0, r1, enc.start_ns, enc.end_ns,
                             max(enc.end_ns, self.now()), self.w, self.h, W.FLAG_KEYFRAME if enc.keyframe else 0, enc.data)
        self._next_frame += 1
        try:
            p.ch.send(W.pack_frame(msg))
            self.frames_sent += 1
        except M2PError as err:
            self._drop(p, err)
        except ConnectionError:
            self._drop(p, None)

    def serve(self, frames: int | None = None) -> None:
        """Serve until :meth:`request_stop` (or ``frames`` frames sent)."""
        while not self._stop and (frames is None or self.frames_sent < frames):
            for key, _ in self._sel.select(timeout=0.05):
                if key.data is None:
                    self._accept()
                else:
                    self._read(key.data)
            self._deadlines()
            p = self.active
            if p is not None and p.pose is not None:
                self._frame_for(p)
