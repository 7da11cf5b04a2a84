"""The daemon's network frame source (``warpd serve --source tcp://HOST:PORT``): a thread of its
own connects to a ``warpd stream-server``, proves the key, sends the head poses the refresh
loop offers, receives and decodes frames, and publishes the newest; the loop never waits on it.

Two threads per connection: the stream thread sends the poses up and reads the frames; the
decoder thread decodes them in order and publishes the newest. The loop's side is two calls that
never block: :meth:`NetworkSource.offer_pose` (once a refresh: the newest pose, predicted to
when its frame should be shown) and :meth:`NetworkSource.newest` (the newest decoded frame not
yet taken, or None); :attr:`NetworkSource.wake_fd` becomes readable when a frame is published,
so the loop's wait serves it like a client's END_FRAME.

With an emulated link (``--net-*``) the connection runs through a relay process of its own
(warp.stream.relay: the link of warp.stream.link, both directions, so a test needs no root and a
warp holding the interpreter lock never holds a release back). A lost frame makes the decoder
wait for a keyframe, which the next pose asks for. A connection that breaks the protocol (or
fails the key, or stalls inside a message) is dropped with one line, then connected again after
:data:`RECONNECT_S`; the display re-warps the last frame meanwhile.
"""

from __future__ import annotations

import os
import queue
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from devices.errors import M2PError
from devices.pose import Pose
from warp.codec import CodecError, Decoder
from warp.errors import WarpError
from warp.stream import wire as W
from warp.stream.auth import ClientHandshake
from warp.stream.channel import MESSAGE_TIMEOUT_NS, Channel
from warp.stream.link import LinkSpec
from warp.stream.relay import Relay

__all__ = ["NetworkSource", "StreamedFrame", "parse_source", "RECONNECT_S", "AUTH_TIMEOUT_S"]

RECONNECT_S = 0.5
"""Wait before connecting again after a failed or dropped connection (s)."""
AUTH_TIMEOUT_S = 2.0
"""The server must complete the handshake within this long (s)."""
CONNECT_TIMEOUT_S = 2.0
RELAY_START_S = 30.0
"""The emulated link's relay process must be running within this long (s) before a connect."""


def parse_source(text: str) -> tuple[str, int]:
    """``tcp://HOST:PORT`` → (host, port)."""
    if not isinstance(text, str) or not text.startswith("tcp://"):
        raise WarpError("--source", f"expected tcp://HOST:PORT (e.g. tcp://127.0.0.1:9400), got {text!r}")
    host, sep, port = text[6:].rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise WarpError("--source", f"expected tcp://HOST:PORT with a port 1..65535, got {text!r}")
    return host.strip("[]"), int(port)


@dataclass
class StreamedFrame:
    """A decoded frame: ``image`` (height, 2·width, 4) RGBA, both eyes side by side; ``msg`` its
    FRAME (timestamps, render pose; data dropped); ``received_ns`` when it arrived (after the
    emulated downlink), ``decode_start_ns``/``decode_end_ns``; all on the daemon's clock."""

    image: np.ndarray
    msg: W.FrameMessage
    received_ns: int
    decode_start_ns: int
    decode_end_ns: int

    @property
    def render_pose(self) -> Pose:
        return Pose(self.msg.orientation, self.msg.position)


class NetworkSource:
    """See the module docstring. ``size`` is the per-eye (width, height) the display expects;
    ``now`` the clock (int ns) every timestamp is taken with; ``log`` gets one line per event."""

    def __init__(self, host: str, port: int, key: bytes, size: tuple[int, int], *, uplink: LinkSpec | None = None,
                 downlink: LinkSpec | None = None, seed: int = 1, realtime: bool = False, log: Callable[[str], None] | None = None,
                 now: Callable[[], int] = time.monotonic_ns, reconnect_s: float = RECONNECT_S,
                 auth_timeout_s: float = AUTH_TIMEOUT_S, message_timeout_ns: int = MESSAGE_TIMEOUT_NS) -> None:
        self.host, self.port, self._key, self.size = host, port, key, size
        self.now, self._log = now, log or (lambda s: None)
        self.emulated = uplink is not None or downlink is not None      # through the relay process
        self.uplink, self.downlink = uplink or LinkSpec(), downlink or LinkSpec()
        self.seed, self.realtime = seed, realtime
        self._relay: Relay | None = None      # the emulated link's process (started with the thread)
        self.reconnect_s, self.auth_timeout_s, self.message_timeout_ns = reconnect_s, auth_timeout_s, int(message_timeout_ns)
        self.wake_fd, self._wake_w = os.pipe()
        self._pose_r, self._pose_w = os.pipe()
        for fd in (self.wake_fd, self._wake_w, self._pose_r, self._pose_w):
            os.set_blocking(fd, False)
        self._pose: tuple[int, int, Pose] | None = None     # (sampled, target, pose), newest offered
        self._newest: StreamedFrame | None = None
        self._lock = threading.Lock()       # guards the two slots only: held for a reference swap
        self._stop = threading.Event()
        self._stopped = False
        self._thread: threading.Thread | None = None
        self.counters = {"source": f"tcp://{host}:{port}", "connected": False, "connects": 0, "drops": 0, "errors": [],
                         "poses_sent": 0, "poses_lost": 0, "frames_received": 0, "frames_lost": 0, "frames_decoded": 0,
                         "frames_superseded": 0, "frames_undecodable": 0, "frames_skipped_for_keyframe": 0,
                         "keyframes_requested": 0}
        self._pose_id = 0

    # -- the loop's side: never blocks ------------------------------------------------------------
    def offer_pose(self, sampled_ns: int, target_ns: int, pose: Pose) -> None:
        """The newest head pose (sampled at ``sampled_ns``, predicted to ``target_ns``)."""
        with self._lock:
            self._pose = (int(sampled_ns), int(target_ns), pose)
        try:
            os.write(self._pose_w, b"p")
        except (BlockingIOError, OSError):
            pass

    def newest(self) -> StreamedFrame | None:
        """The newest decoded frame not taken yet (taking it), else None; drains :attr:`wake_fd`."""
        _drain(self.wake_fd)
        with self._lock:
            f, self._newest = self._newest, None
        return f

    # -- lifecycle -------------------------------------------------------------------------------
    def start(self) -> "NetworkSource":
        if self.emulated:
            self._relay = Relay(self.uplink, self.downlink, self.seed, self.realtime)
        self._thread = threading.Thread(target=self._run, name="warpd-stream", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and the relay, close the pipes; once (a second call does nothing: the
        pipes' numbers may belong to other files by then)."""
        if self._stopped:
            return
        self._stopped = True
        self._stop.set()
        try:
            os.write(self._pose_w, b"q")
        except OSError:
            pass
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self._relay is not None:
            self._relay.close()
            self._relay = None
        for fd in (self.wake_fd, self._wake_w, self._pose_r, self._pose_w):
            try:
                os.close(fd)
            except OSError:
                pass

    def stats(self) -> dict:
        c = dict(self.counters)
        c["errors"] = list(c["errors"])
        c["link"] = {"delay_ms": self.uplink.delay_ns / 1e6, "jitter_ms": self.uplink.jitter_ns / 1e6, "loss": self.uplink.loss}
        return c

    # -- the thread ------------------------------------------------------------------------------
    def _event(self, text: str, error: bool) -> None:
        if error:
            self.counters["drops"] += 1
            if len(self.counters["errors"]) < 20:
                self.counters["errors"].append(text)
        self._log(f"warpd: stream: {text}")

    def _run(self) -> None:
        failing = False
        while not self._stop.is_set():
            ch = None
            try:
                if self._relay is not None and not self._relay.wait_ready(RELAY_START_S):
                    raise OSError(f"the link's relay process did not start within {RELAY_START_S:g} s")
                s = socket.create_connection((self.host, self.port), timeout=CONNECT_TIMEOUT_S)
                if self._relay is not None:
                    s = self._relay.attach(s)
                ch = Channel(s, f"stream-server {self.host}:{self.port}", message_timeout_ns=self.message_timeout_ns)
                self._handshake(ch)
                failing = False
                self.counters["connects"] += 1
                self.counters["connected"] = True
                self._log(f"warpd: stream: connected to {ch.peer}, authenticated")
                self._serve(ch)
            except OSError as err:          # could not connect: said once until it works again
                if not failing:
                    self._event(f"cannot connect to {self.host}:{self.port}: {err.strerror or err}; retrying every {self.reconnect_s:g} s", False)
                failing = True
            except M2PError as err:
                self._event(f"dropped: {err.line()}", True)
            except ConnectionError as err:
                self._event(f"dropped: {err}", True)
            finally:
                self.counters["connected"] = False
                if ch is not None:
                    ch.close()
                if self._relay is not None:
                    self._count_losses(self._relay.status)
            self._stop.wait(self.reconnect_s)

    def _count_losses(self, status: int) -> None:
        """The relay's status bytes: one per message its link lost."""
        try:
            while data := os.read(status, 4096):
                self.counters["poses_lost"] += data.count(b"p")
                self.counters["frames_lost"] += data.count(b"f")
        except (BlockingIOError, OSError):
            pass

    def _wait_message(self, ch: Channel, allowed: set[int], deadline_ns: int, what: str):
        """One message of ``allowed`` types before ``deadline_ns`` (on :attr:`now`'s clock)."""
        while True:
            m = ch.read(allowed, self.now())
            if m is not None:
                if m[0] == W.MessageType.ERROR:
                    raise W.StreamError(f"{ch.peer}: ERROR", m[1].text)
                return m[1]
            left = (deadline_ns - self.now()) / 1e9
            if left <= 0 or self._stop.is_set():
                raise W.StreamError(f"{ch.peer}: {what}", f"no answer within {self.auth_timeout_s:g} s (a stalled or silent peer)")
            select.select([ch], [], [], min(left, 0.05))

    def _handshake(self, ch: Channel) -> None:
        hs = ClientHandshake(self._key, ch.peer)
        deadline = self.now() + int(self.auth_timeout_s * 1e9)
        ch.send(W.pack(W.MessageType.CHALLENGE, hs.start()))
        proof = hs.on_server_proof(self._wait_message(ch, {W.MessageType.SERVER_PROOF, W.MessageType.ERROR}, deadline, "SERVER_PROOF"))
        ch.send(W.pack(W.MessageType.CLIENT_PROOF, proof))
        self._wait_message(ch, {W.MessageType.AUTH_OK, W.MessageType.ERROR}, deadline, "AUTH_OK")
        hs.on_ok()

    def _serve(self, ch: Channel) -> None:
        """The connection's loop: poses up and frames down through the emulated link, each
        released at its time; decoding is the decoder thread's (:meth:`_decode_frames`), so a
        frame being decoded never holds a release back."""
        self._want_key = True               # a new connection's first frame is a keyframe anyway
        self._decode_error: M2PError | None = None
        frames: queue.SimpleQueue = queue.SimpleQueue()
        decoding = threading.Thread(target=self._decode_frames, args=(frames, ch.peer, _scheduling()), name="warpd-stream-decode",
                                    daemon=True)
        decoding.start()
        try:
            self._carry(ch, frames)
        finally:
            frames.put(None)
            decoding.join(timeout=5)

    def _carry(self, ch: Channel, frames: queue.SimpleQueue) -> None:
        allowed = {W.MessageType.FRAME, W.MessageType.ERROR}
        status = self._relay.status if self._relay is not None else None
        watch = [ch, self._pose_r] + ([status] if status is not None else [])
        while not self._stop.is_set():
            if self._decode_error is not None:
                raise self._decode_error
            ready, _, _ = select.select(watch, [], [], 0.05)
            if status is not None and status in ready:
                self._count_losses(status)
            if self._pose_r in ready:
                _drain(self._pose_r)
                with self._lock:
                    offered, self._pose = self._pose, None
                if offered is not None:
                    sampled, target, pose = offered
                    self._pose_id += 1
                    flags = W.FLAG_WANT_KEYFRAME if self._want_key else 0
                    msg = W.PoseMessage(self._pose_id, sampled, self.now(), target, tuple(pose.orientation), tuple(pose.position), flags)
                    ch.send(W.pack_pose(msg))
                    self.counters["poses_sent"] += 1
            if ch in ready:
                while (m := ch.read(allowed, self.now())) is not None:
                    mtype, body = m
                    if mtype == W.MessageType.ERROR:
                        raise W.StreamError(f"{ch.peer}: ERROR", body.text)
                    w, h = self.size
                    if (body.width, body.height) != (w, h):
                        raise W.StreamError(f"{ch.peer}: FRAME.size", f"{body.width}x{body.height} per eye, this display is {w}x{h}: "
                                                                       "give the server the same --headset and --set")
                    self.counters["frames_received"] += 1
                    frames.put((self.now(), body))
            ch.check_deadline(self.now())

    def _decode_frames(self, frames: queue.SimpleQueue, peer: str, scheduling: tuple[int, int] | None) -> None:
        """The decoder thread of one connection: each released frame in order (None ends it),
        skipped until a keyframe after a gap or an undecodable one (the next pose asks for one),
        decoded, published as the newest; a decoded image of the wrong size ends the connection
        (the stream thread raises it). It runs under the stream thread's ``scheduling`` (policy,
        priority): under ``--realtime`` both are SCHED_FIFO, as every thread sharing the
        interpreter lock with the refresh loop must be (warp.daemon.server._realtime)."""
        if scheduling is not None:
            try:
                os.sched_setscheduler(0, scheduling[0] | os.SCHED_RESET_ON_FORK, os.sched_param(scheduling[1]))
            except OSError:
                pass
        decoder = Decoder(clock=self.now)
        last_id = None
        while (item := frames.get()) is not None:
            if self._decode_error is not None:
                continue
            released, body = item
            key = bool(body.flags & W.FLAG_KEYFRAME)
            gap = last_id is not None and body.frame_id != last_id + 1
            last_id = body.frame_id
            if gap and not key:
                if not self._want_key:
                    self.counters["keyframes_requested"] += 1
                self._want_key = True
            if self._want_key and not key:
                self.counters["frames_skipped_for_keyframe"] += 1
                continue
            if key:
                self._want_key = False
            try:
                d = decoder.decode(body.data)
            except CodecError:
                self.counters["frames_undecodable"] += 1
                if not self._want_key:
                    self.counters["keyframes_requested"] += 1
                self._want_key = True
                continue
            w, h = self.size
            if d.image.shape[0] < h or d.image.shape[1] != 2 * w:
                self._decode_error = W.StreamError(f"{peer}: FRAME.data", f"decoded {d.image.shape[1]}x{d.image.shape[0]}, expected {2 * w}x{h}")
                continue
            rgba = np.empty((h, 2 * w, 4), np.uint8)
            rgba[..., :3] = d.image[:h]
            rgba[..., 3] = 255
            self.counters["frames_decoded"] += 1
            f = StreamedFrame(rgba, _without_data(body), released, d.start_ns, d.end_ns)
            with self._lock:
                if self._newest is not None:
                    self.counters["frames_superseded"] += 1
                self._newest = f
            try:
                os.write(self._wake_w, b"f")
            except (BlockingIOError, OSError):
                pass


def _scheduling() -> tuple[int, int] | None:
    """The calling thread's (policy, priority) when it is real-time, else None."""
    try:
        policy = os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK
        return (policy, os.sched_getparam(0).sched_priority) if policy in (os.SCHED_FIFO, os.SCHED_RR) else None
    except (OSError, AttributeError):
        return None


def _drain(fd: int) -> None:
    """Read the non-blocking pipe ``fd`` empty, never waiting: its bytes only say "look" (a frame
    published, a pose offered), so they are dropped. An empty pipe (BlockingIOError) or one
    already closed by :meth:`NetworkSource.stop` (OSError) ends it."""
    try:
        while os.read(fd, 4096):
            pass
    except OSError:                 # BlockingIOError included: the pipe is empty
        pass


def _without_data(m: W.FrameMessage) -> W.FrameMessage:
    from dataclasses import replace

    return replace(m, data=b"")
