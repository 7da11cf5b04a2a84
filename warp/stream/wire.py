"""The streaming wire (``warpd stream-server`` ↔ ``warpd serve --source tcp://``), version 1.

Every message is a 12-byte header, then ``length`` payload bytes, little-endian:
magic ``M2PN``, u16 version (1), u16 type, u32 length. The header is checked (magic, version, a
type allowed in the connection's state, the length against the type's exact size or bound)
before one byte of the payload is read or allocated; then every field is checked. Any violation
is a :class:`StreamError` naming the peer and the field; the connection is dropped.

Times in messages are int nanoseconds: the client's (``*_client``) on the daemon's monotonic
clock, the server's (``*_server``) on the server's; only differences within one clock are used,
so the two machines' clocks need not agree.

Messages (type, direction, payload bytes):

* 1 ``CHALLENGE`` c→s 32: the client's nonce. 2 ``SERVER_PROOF`` s→c 64: the server's nonce,
  then its HMAC. 3 ``CLIENT_PROOF`` c→s 32: the client's HMAC. 4 ``AUTH_OK`` s→c 0.
  (warp.stream.auth: before ``AUTH_OK`` nothing else is accepted either way.)
* 5 ``ERROR`` either way, 2..202: u16 code, UTF-8 text; the sender closes after it.
* 16 ``POSE`` c→s 96: the pose a frame is wanted for (:class:`PoseMessage`).
* 32 ``FRAME`` s→c 184 + n, 1 ≤ n ≤ :data:`MAX_FRAME_BYTES`: a rendered, encoded frame with its
  render pose and timestamps (:class:`FrameMessage`), both eyes side by side in one H.264 picture.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from warp.errors import WarpError

__all__ = ["StreamError", "MAGIC", "VERSION", "HEADER", "MessageType", "PoseMessage", "FrameMessage", "ErrorMessage",
           "MAX_FRAME_BYTES", "MAX_SIDE_PX", "pack", "check_header", "parse", "FLAG_KEYFRAME", "FLAG_WANT_KEYFRAME"]

MAGIC = b"M2PN"
VERSION = 1
HEADER = struct.Struct("<4sHHI")
MAX_FRAME_BYTES = 8 << 20
"""Largest encoded frame accepted (bytes): 8 MiB, an intra frame of 4K at a high bitrate."""
MAX_SIDE_PX = 8192
MAX_ERROR_TEXT = 200


class StreamError(WarpError):
    """A peer broke the streaming protocol (or failed authentication); ``where`` names the peer
    and the field."""


class MessageType:
    CHALLENGE = 1
    SERVER_PROOF = 2
    CLIENT_PROOF = 3
    AUTH_OK = 4
    ERROR = 5
    POSE = 16
    FRAME = 32


NAMES = {v: k for k, v in vars(MessageType).items() if not k.startswith("_")}

FLAG_WANT_KEYFRAME = 1
"""POSE flag: the client lost a frame and needs a keyframe to decode again."""
FLAG_KEYFRAME = 1
"""FRAME flag: the picture decodes alone (an IDR frame)."""

_POSE = struct.Struct("<Qqqq ddddddd II")        # 96
_FRAME = struct.Struct("<QQqqq dddddddd ffff qqqqqq IIII")  # 184: see FrameMessage
_ERROR = struct.Struct("<H")

assert _POSE.size == 96 and _FRAME.size == 184


def _fixed(n: int) -> tuple[int, int]:
    return n, n


SIZES = {
    MessageType.CHALLENGE: _fixed(32),
    MessageType.SERVER_PROOF: _fixed(64),
    MessageType.CLIENT_PROOF: _fixed(32),
    MessageType.AUTH_OK: _fixed(0),
    MessageType.ERROR: (2, 2 + MAX_ERROR_TEXT),
    MessageType.POSE: _fixed(_POSE.size),
    MessageType.FRAME: (_FRAME.size + 1, _FRAME.size + MAX_FRAME_BYTES),
}
"""Payload bytes (min, max) of each type: a header promising anything else is refused at once."""


@dataclass(frozen=True)
class PoseMessage:
    """The daemon's head pose, sent up for the server to render at: ``pose_id`` (increasing),
    ``sampled_client`` (the instant the tracker sample describes), ``sent_client`` (when the
    daemon handed it to the link), ``target_client`` (the display time it is predicted to, OpenXR's
    predictedDisplayTime), orientation (x, y, z, w) and position (m) world from head, ``flags``
    (:data:`FLAG_WANT_KEYFRAME`)."""

    pose_id: int
    sampled_client: int
    sent_client: int
    target_client: int
    orientation: tuple[float, float, float, float]
    position: tuple[float, float, float]
    flags: int = 0


@dataclass(frozen=True)
class FrameMessage:
    """A frame rendered at a :class:`PoseMessage`'s pose: ``frame_id`` (increasing), the pose's
    ``pose_id``, ``sampled_client``, ``sent_client`` and ``target_client`` echoed, the render pose
    (orientation, position: world from head), ``fov`` (radians: left, right, up, down, both
    eyes), the server's timestamps (``pose_received``, ``render_start``, ``render_end``,
    ``encode_start``, ``encode_end``, ``sent``: ns on the server's clock), the per-eye ``width`` and
    ``height``, ``flags`` (:data:`FLAG_KEYFRAME`) and ``data`` (an H.264 access unit of the
    2·width × height picture, left eye left)."""

    frame_id: int
    pose_id: int
    sampled_client: int
    sent_client: int
    target_client: int
    orientation: tuple[float, float, float, float]
    position: tuple[float, float, float]
    fov: tuple[float, float, float, float]
    pose_received: int
    render_start: int
    render_end: int
    encode_start: int
    encode_end: int
    sent: int
    width: int
    height: int
    flags: int
    data: bytes


@dataclass(frozen=True)
class ErrorMessage:
    """The peer's last word before it closes: ``code`` (1 malformed, 2 denied), ``text``."""

    code: int
    text: str


def check_header(header: bytes, allowed: frozenset[int] | set[int], peer: str) -> tuple[int, int]:
    """(type, length) of a 12-byte header, checked against the types ``allowed`` now and the
    type's size bounds, before any payload is read."""
    if len(header) != HEADER.size:
        raise StreamError(f"{peer}: header", f"truncated: {len(header)} of {HEADER.size} bytes")
    magic, version, mtype, length = HEADER.unpack(header)
    if magic != MAGIC:
        raise StreamError(f"{peer}: magic", f"expected {MAGIC!r}, got {magic!r}: not an m2p stream")
    if version != VERSION:
        raise StreamError(f"{peer}: version", f"version {version} is not supported (this end speaks {VERSION})")
    if mtype not in SIZES:
        raise StreamError(f"{peer}: type", f"unknown message type {mtype}")
    if mtype not in allowed:
        raise StreamError(f"{peer}: type", f"{NAMES[mtype]} is not allowed now (expected {', '.join(NAMES[t] for t in sorted(allowed))})")
    lo, hi = SIZES[mtype]
    if not lo <= length <= hi:
        raise StreamError(f"{peer}: length", f"{NAMES[mtype]} of {length} bytes (allowed {lo}..{hi})")
    return mtype, length


def pack(mtype: int, payload: bytes) -> bytes:
    """One message: header + payload."""
    return HEADER.pack(MAGIC, VERSION, mtype, len(payload)) + payload


def pack_pose(m: PoseMessage) -> bytes:
    return pack(MessageType.POSE, _POSE.pack(m.pose_id, m.sampled_client, m.sent_client, m.target_client,
                                             *m.orientation, *m.position, m.flags, 0))


def pack_frame(m: FrameMessage) -> bytes:
    fixed = _FRAME.pack(m.frame_id, m.pose_id, m.sampled_client, m.sent_client, m.target_client, *m.orientation, *m.position,
                        0.0, *m.fov, m.pose_received, m.render_start, m.render_end, m.encode_start, m.encode_end, m.sent,
                        m.width, m.height, m.flags, len(m.data))
    return pack(MessageType.FRAME, fixed + m.data)


def pack_error(code: int, text: str) -> bytes:
    raw = text.encode("utf-8")[:MAX_ERROR_TEXT]
    while raw:
        try:
            raw.decode("utf-8")
            break
        except UnicodeDecodeError:
            raw = raw[:-1]
    return pack(MessageType.ERROR, _ERROR.pack(code) + raw)


def _pose_ok(q, p, peer: str, what: str) -> None:
    if not all(math.isfinite(x) for x in (*q, *p)):
        raise StreamError(f"{peer}: {what}", "not finite")
    n = math.sqrt(sum(x * x for x in q))
    if abs(n - 1.0) > 0.01:
        raise StreamError(f"{peer}: {what}.orientation", f"not a unit quaternion (|q| = {n:.4g})")
    if max(abs(x) for x in p) > 1000.0:
        raise StreamError(f"{peer}: {what}.position", "beyond 1000 m")


def _time_ok(t: int, peer: str, field: str) -> None:
    if not 0 <= t < 1 << 62:
        raise StreamError(f"{peer}: {field}", f"time {t} out of range [0, 2^62)")


def parse(mtype: int, payload: bytes, peer: str):
    """The message of a checked header's type from exactly its payload, every field checked.
    Auth messages come back as their bytes."""
    if mtype in (MessageType.CHALLENGE, MessageType.SERVER_PROOF, MessageType.CLIENT_PROOF, MessageType.AUTH_OK):
        return payload
    if mtype == MessageType.ERROR:
        (code,) = _ERROR.unpack_from(payload)
        return ErrorMessage(code, payload[2:].decode("utf-8", "replace"))
    if mtype == MessageType.POSE:
        pid, sampled, sent, target, qx, qy, qz, qw, px, py, pz, flags, pad = _POSE.unpack(payload)
        if flags & ~FLAG_WANT_KEYFRAME or pad:
            raise StreamError(f"{peer}: POSE.flags", f"unknown flags {flags:#x} / padding {pad:#x}")
        for name, t in (("sampled", sampled), ("sent", sent), ("target", target)):
            _time_ok(t, peer, f"POSE.{name}")
        _pose_ok((qx, qy, qz, qw), (px, py, pz), peer, "POSE")
        return PoseMessage(pid, sampled, sent, target, (qx, qy, qz, qw), (px, py, pz), flags)
    if mtype == MessageType.FRAME:
        v = _FRAME.unpack_from(payload)
        fid, pid, sampled, sent_c, target = v[:5]
        q, p, pad, fov = v[5:9], v[9:12], v[12], v[13:17]
        times = v[17:23]
        w, h, flags, n = v[23:27]
        if n != len(payload) - _FRAME.size:
            raise StreamError(f"{peer}: FRAME.data_length", f"{n} bytes said, {len(payload) - _FRAME.size} sent")
        if pad != 0.0 or flags & ~FLAG_KEYFRAME:
            raise StreamError(f"{peer}: FRAME.flags", f"unknown flags {flags:#x} or non-zero padding")
        if not (2 <= w <= MAX_SIDE_PX // 2 and 2 <= h <= MAX_SIDE_PX):
            raise StreamError(f"{peer}: FRAME.size", f"{w}x{h} per eye is out of range")
        _pose_ok(q, p, peer, "FRAME")
        left, right, up, down = fov
        half = math.pi / 2
        if not all(math.isfinite(x) for x in fov) or not (-half < left < right < half and -half < down < up < half):
            raise StreamError(f"{peer}: FRAME.fov", f"not a field of view: {fov}")
        for name, t in zip(("sampled", "sent_client", "target"), (sampled, sent_c, target)):
            _time_ok(t, peer, f"FRAME.{name}")
        for name, t in zip(("pose_received", "render_start", "render_end", "encode_start", "encode_end", "sent"), times):
            _time_ok(t, peer, f"FRAME.{name}")
        if list(times) != sorted(times):
            raise StreamError(f"{peer}: FRAME.times", "the server's timestamps are not in order (received, render, encode, sent)")
        return FrameMessage(fid, pid, sampled, sent_c, target, tuple(q), tuple(p), tuple(fov), *times, w, h, flags,
                            bytes(payload[_FRAME.size:]))
    raise StreamError(f"{peer}: type", f"unknown message type {mtype}")   # unreachable after check_header
