"""The warpd wire protocol: versioned, length-prefixed binary messages over a Unix stream socket.

Every message is a 12-byte header followed by a payload (all integers and floats little-endian)::

    magic   4 bytes  b"M2PW"
    version u16      PROTOCOL_VERSION
    type    u16      one of MessageType
    length  u32      payload bytes that follow

The receiver checks magic, version, type and ``length`` against that type's allowed payload
sizes (:data:`PAYLOAD_SIZES`) *before* it reads or allocates the payload, so a hostile length
costs nothing; then every field is decoded and validated (:func:`decode`), and a bad message is
a :class:`ProtocolError` naming the peer and the field. Image pixels never travel on the socket:
they live in POSIX shared memory (:mod:`warp.shm`) whose names the daemon sends in ``WELCOME``.

Field names follow OpenXR where OpenXR has one (``predictedDisplayTime``,
``predictedDisplayPeriod``, ``XrPosef`` orientation x,y,z,w + position, ``XrFovf`` angleLeft,
angleRight, angleUp, angleDown, ``XrCompositionLayerDepthInfoKHR`` minDepth, maxDepth, nearZ,
farZ). Times are int64 nanoseconds on the daemon's monotonic clock (CLOCK_MONOTONIC; a client on
the same machine reads the same clock). The byte layout of every message is in
docs/warpd-protocol.md; this module is the one implementation of it in Python.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from enum import IntEnum

from warp.errors import WarpError

__all__ = [
    "MAGIC", "PROTOCOL_VERSION", "HEADER", "HEADER_SIZE", "MessageType", "PAYLOAD_SIZES",
    "MAX_LAYERS", "MAX_NAME_BYTES", "MAX_TEXT_BYTES", "MAX_STATS_BYTES", "LAYER_SIZE",
    "ProtocolError", "check_header", "encode", "decode", "Header",
    "Hello", "WaitFrame", "Locate", "Acquire", "Release", "EndFrame", "StatsRequest", "Bye",
    "Welcome", "FrameTiming", "Location", "ImageIndex", "Ok", "Error", "Stats",
    "ProjectionView", "ProjectionLayer", "QuadLayer", "SWAPCHAIN_PROJECTION", "SWAPCHAIN_QUAD",
    "SCAN_CODES", "ERROR_CODES",
]

MAGIC = b"M2PW"
PROTOCOL_VERSION = 1
HEADER = struct.Struct("<4sHHI")
HEADER_SIZE = HEADER.size  # 12

MAX_LAYERS = 4
"""Layers one END_FRAME may carry (one projection layer and up to three quads)."""
MAX_NAME_BYTES = 32
"""Client application name, UTF-8, NUL-padded."""
MAX_TEXT_BYTES = 200
"""ERROR message text, UTF-8."""
MAX_STATS_BYTES = 16384
"""STATS payload: the daemon's last-second summary as UTF-8 JSON."""
SHM_NAME_BYTES = 64
MAX_TIME_NS = 2**62
"""Times are within [0, 2**62) ns (146 years of monotonic clock)."""
MAX_POSITION_M = 1000.0
MAX_QUAD_SIZE_M = 100.0

SWAPCHAIN_PROJECTION = 0
SWAPCHAIN_QUAD = 1

SCAN_CODES = {"top-to-bottom": 0, "bottom-to-top": 1, "left-to-right": 2, "right-to-left": 3}
ERROR_CODES = {"malformed": 1, "state": 2, "busy": 3, "unsupported": 4, "denied": 5, "internal": 6}


class MessageType(IntEnum):
    # client -> daemon
    HELLO = 1
    WAIT_FRAME = 2
    LOCATE = 3
    ACQUIRE = 4
    RELEASE = 5
    END_FRAME = 6
    STATS_REQUEST = 7
    BYE = 8
    # daemon -> client
    WELCOME = 0x81
    FRAME_TIMING = 0x82
    LOCATION = 0x83
    IMAGE_INDEX = 0x84
    OK = 0x85
    ERROR = 0x86
    STATS = 0x87


class ProtocolError(WarpError):
    """A message that breaks the protocol; ``where`` names the peer and the field."""

    def __init__(self, where: str | None, what: str, code: str = "malformed") -> None:
        super().__init__(where, what)
        self.code = code


# -- payload layouts -------------------------------------------------------------------------
_HELLO = struct.Struct(f"<II II {MAX_NAME_BYTES}s")          # flags, reserved, quadWidth, quadHeight, name
_LOCATE = struct.Struct("<q")                                 # time
_ACQUIRE = struct.Struct("<I")                                # swapchain
_RELEASE = struct.Struct("<II")                               # swapchain, index
_END_HEAD = struct.Struct("<QqII")                            # frameId, displayTime, layerCount, reserved
_VIEW = struct.Struct("<7f4f4f")                              # pose (x,y,z,w, px,py,pz), fov (l,r,u,d), depth (min,max,near,far)
_LAYER_HEAD = struct.Struct("<HHI")                           # layerType, flags, imageIndex
LAYER_SIZE = 128
_QUAD_BODY = struct.Struct("<7f2fI")                          # pose, size (w,h), eyeVisibility
_WELCOME = struct.Struct(f"<HHI II II II 8f B3x I II {SHM_NAME_BYTES}s {SHM_NAME_BYTES}s {SHM_NAME_BYTES}s")
_FRAME_TIMING = struct.Struct("<Qqqq I4x")                    # frameId, predictedDisplayTime, predictedDisplayPeriod, wakeTime, shouldRender
_LOCATION = struct.Struct("<q7dI4x")                          # time, pose, flags
_IMAGE_INDEX = struct.Struct("<II")                           # swapchain, index
_OK = struct.Struct("<H2x")                                   # the request type answered
_ERROR_HEAD = struct.Struct(f"<H{MAX_NAME_BYTES}s")           # code, field; then UTF-8 text

PAYLOAD_SIZES: dict[MessageType, tuple[int, int]] = {
    MessageType.HELLO: (_HELLO.size, _HELLO.size),
    MessageType.WAIT_FRAME: (0, 0),
    MessageType.LOCATE: (_LOCATE.size, _LOCATE.size),
    MessageType.ACQUIRE: (_ACQUIRE.size, _ACQUIRE.size),
    MessageType.RELEASE: (_RELEASE.size, _RELEASE.size),
    MessageType.END_FRAME: (_END_HEAD.size + LAYER_SIZE, _END_HEAD.size + MAX_LAYERS * LAYER_SIZE),
    MessageType.STATS_REQUEST: (0, 0),
    MessageType.BYE: (0, 0),
    MessageType.WELCOME: (_WELCOME.size, _WELCOME.size),
    MessageType.FRAME_TIMING: (_FRAME_TIMING.size, _FRAME_TIMING.size),
    MessageType.LOCATION: (_LOCATION.size, _LOCATION.size),
    MessageType.IMAGE_INDEX: (_IMAGE_INDEX.size, _IMAGE_INDEX.size),
    MessageType.OK: (_OK.size, _OK.size),
    MessageType.ERROR: (_ERROR_HEAD.size, _ERROR_HEAD.size + MAX_TEXT_BYTES),
    MessageType.STATS: (0, MAX_STATS_BYTES),
}
"""Allowed (smallest, largest) payload size of every message type, bytes."""

HELLO_WANTS_DEPTH = 1
HELLO_WANTS_QUADS = 2
LAYER_HAS_DEPTH = 1
LOCATION_ORIENTATION_VALID = 1
LOCATION_POSITION_VALID = 2
LOCATION_STALE = 4


@dataclass(frozen=True, slots=True)
class Header:
    type: MessageType
    length: int


def check_header(data: bytes, peer: str = "peer") -> Header:
    """Decode and check a 12-byte header: magic, version, known type, length within that type's
    limits. Nothing of the payload has been read when this runs."""
    if len(data) != HEADER_SIZE:
        raise ProtocolError(f"{peer}: header", f"needs {HEADER_SIZE} bytes, got {len(data)}")
    magic, version, mtype, length = HEADER.unpack(data)
    if magic != MAGIC:
        raise ProtocolError(f"{peer}: magic", f"expected {MAGIC!r}, got {magic!r}")
    if version != PROTOCOL_VERSION:
        raise ProtocolError(f"{peer}: version", f"this daemon speaks protocol version {PROTOCOL_VERSION}, got {version}", "unsupported")
    try:
        t = MessageType(mtype)
    except ValueError:
        raise ProtocolError(f"{peer}: type", f"unknown message type {mtype}") from None
    lo, hi = PAYLOAD_SIZES[t]
    if not lo <= length <= hi:
        want = f"{lo}" if lo == hi else f"{lo}..{hi}"
        raise ProtocolError(f"{peer}: length", f"{t.name} payload must be {want} bytes, got {length}")
    if t is MessageType.END_FRAME and (length - _END_HEAD.size) % LAYER_SIZE:
        raise ProtocolError(f"{peer}: length", f"END_FRAME payload must be {_END_HEAD.size} + a multiple of {LAYER_SIZE} bytes, got {length}")
    return Header(t, length)


# -- message classes ---------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Hello:
    """Client → daemon, first message. ``flags``: 1 = wants a depth plane, 2 = wants a quad
    swapchain of ``quadWidth`` x ``quadHeight`` px. ``name``: the application's name."""

    name: str = "client"
    flags: int = 0
    quadWidth: int = 0
    quadHeight: int = 0


@dataclass(frozen=True, slots=True)
class WaitFrame:
    """xrWaitFrame: ask when to start the next frame and for which display time."""


@dataclass(frozen=True, slots=True)
class Locate:
    """xrLocateViews/xrLocateSpace: the head pose predicted for ``time`` (ns)."""

    time: int


@dataclass(frozen=True, slots=True)
class Acquire:
    """xrAcquireSwapchainImage (+ xrWaitSwapchainImage: the answer is an image free now)."""

    swapchain: int = SWAPCHAIN_PROJECTION


@dataclass(frozen=True, slots=True)
class Release:
    """xrReleaseSwapchainImage: the client finished writing image ``index``."""

    swapchain: int
    index: int


@dataclass(frozen=True, slots=True)
class ProjectionView:
    """XrCompositionLayerProjectionView (+ XrCompositionLayerDepthInfoKHR): the pose (world from
    eye, x,y,z,w + metres) and fov (radians) one eye was rendered with; depth range used when the
    layer carries depth (window depth in [minDepth, maxDepth], planes nearZ/farZ metres)."""

    orientation: tuple[float, float, float, float]
    position: tuple[float, float, float]
    fov: tuple[float, float, float, float]
    minDepth: float = 0.0
    maxDepth: float = 1.0
    nearZ: float = 0.05
    farZ: float = 100.0


@dataclass(frozen=True, slots=True)
class ProjectionLayer:
    """XrCompositionLayerProjection: swapchain image ``imageIndex``, one view per eye (left,
    right); ``depth``: the image's depth plane is valid (XrCompositionLayerDepthInfoKHR)."""

    imageIndex: int
    views: tuple[ProjectionView, ProjectionView]
    depth: bool = False


@dataclass(frozen=True, slots=True)
class QuadLayer:
    """XrCompositionLayerQuad in VIEW space (head-locked): image ``imageIndex`` of the quad
    swapchain, centre pose in the eye's space, size metres, eyeVisibility 0 both, 1 left, 2 right."""

    imageIndex: int
    orientation: tuple[float, float, float, float]
    position: tuple[float, float, float]
    size: tuple[float, float]
    eyeVisibility: int = 0


@dataclass(frozen=True, slots=True)
class EndFrame:
    """xrEndFrame: the frame ``frameId`` (from FRAME_TIMING) for ``displayTime`` with its layers."""

    frameId: int
    displayTime: int
    layers: tuple = ()


@dataclass(frozen=True, slots=True)
class StatsRequest:
    """Ask for the daemon's last-second summary (``warpd stats``)."""


@dataclass(frozen=True, slots=True)
class Bye:
    """Client leaving cleanly."""


@dataclass(frozen=True, slots=True)
class Welcome:
    """Daemon → client after HELLO: the display and the swapchains.

    ``refreshNumerator/refreshDenominator``: refresh rate in Hz as a fraction. ``width``/``height``:
    per-eye image size (recommendedImageRect), the display's own. ``fov``: default fov per eye
    (left eye's four angles, then the right eye's), radians. ``scan``: SCAN_CODES. ``imageCount``
    images in the projection swapchain; each image holds both eyes (left then right), colour RGBA8
    sRGB row 0 = top, depth float32 window depth. Shared-memory names are empty when absent."""

    session: int
    width: int
    height: int
    refreshNumerator: int
    refreshDenominator: int
    fov: tuple[float, ...]
    scan: int
    imageCount: int
    quadWidth: int
    quadHeight: int
    colorName: str
    depthName: str
    quadName: str
    version: int = PROTOCOL_VERSION
    flags: int = 0


@dataclass(frozen=True, slots=True)
class FrameTiming:
    """XrFrameState: ``frameId``; ``predictedDisplayTime`` (ns, the middle of the interval the frame
    is shown in); ``predictedDisplayPeriod`` (ns); ``wakeTime``: when the client should start the
    frame to make it in time; ``shouldRender``."""

    frameId: int
    predictedDisplayTime: int
    predictedDisplayPeriod: int
    wakeTime: int
    shouldRender: int = 1


@dataclass(frozen=True, slots=True)
class Location:
    """XrSpaceLocation of the head: pose at ``time``; flags 1 orientation valid, 2 position valid,
    4 stale (the tracker has not delivered recently)."""

    time: int
    orientation: tuple[float, float, float, float]
    position: tuple[float, float, float]
    flags: int


@dataclass(frozen=True, slots=True)
class ImageIndex:
    swapchain: int
    index: int


@dataclass(frozen=True, slots=True)
class Ok:
    request: int


@dataclass(frozen=True, slots=True)
class Error:
    """The daemon's last word to a client before it drops it: ERROR_CODES, the field, a message."""

    code: int
    field: str
    message: str


@dataclass(frozen=True, slots=True)
class Stats:
    json: str = field(default="{}")


_TYPE_OF = {
    Hello: MessageType.HELLO, WaitFrame: MessageType.WAIT_FRAME, Locate: MessageType.LOCATE,
    Acquire: MessageType.ACQUIRE, Release: MessageType.RELEASE, EndFrame: MessageType.END_FRAME,
    StatsRequest: MessageType.STATS_REQUEST, Bye: MessageType.BYE, Welcome: MessageType.WELCOME,
    FrameTiming: MessageType.FRAME_TIMING, Location: MessageType.LOCATION, ImageIndex: MessageType.IMAGE_INDEX,
    Ok: MessageType.OK, Error: MessageType.ERROR, Stats: MessageType.STATS,
}


def _fixed(text: str, size: int, where: str) -> bytes:
    raw = text.encode("utf-8")
    if len(raw) > size:
        raise ProtocolError(where, f"at most {size} UTF-8 bytes, got {len(raw)}")
    return raw


def _text(raw: bytes, where: str) -> str:
    raw = raw.rstrip(b"\0")
    if b"\0" in raw:
        raise ProtocolError(where, "NUL inside the text")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ProtocolError(where, "not UTF-8") from None
    if not text.isprintable():
        raise ProtocolError(where, "control characters in the text")
    return text


def _layer_bytes(layer: object) -> bytes:
    if isinstance(layer, ProjectionLayer):
        out = _LAYER_HEAD.pack(1, LAYER_HAS_DEPTH if layer.depth else 0, layer.imageIndex)
        for v in layer.views:
            out += _VIEW.pack(*v.orientation, *v.position, *v.fov, v.minDepth, v.maxDepth, v.nearZ, v.farZ)
    elif isinstance(layer, QuadLayer):
        out = _LAYER_HEAD.pack(2, 0, layer.imageIndex) + _QUAD_BODY.pack(*layer.orientation, *layer.position, *layer.size, layer.eyeVisibility)
    else:
        raise ProtocolError("end frame", f"a layer must be a ProjectionLayer or QuadLayer, got {type(layer).__name__}")
    return out.ljust(LAYER_SIZE, b"\0")


def encode(msg: object) -> bytes:
    """Header + payload of a message object (the inverse of :func:`decode`)."""
    t = _TYPE_OF.get(type(msg))
    if t is None:
        raise ProtocolError("encode", f"not a message: {type(msg).__name__}")
    m = msg
    if isinstance(m, Hello):
        body = _HELLO.pack(m.flags, 0, m.quadWidth, m.quadHeight, _fixed(m.name, MAX_NAME_BYTES, "name"))
    elif isinstance(m, (WaitFrame, StatsRequest, Bye)):
        body = b""
    elif isinstance(m, Locate):
        body = _LOCATE.pack(m.time)
    elif isinstance(m, Acquire):
        body = _ACQUIRE.pack(m.swapchain)
    elif isinstance(m, Release):
        body = _RELEASE.pack(m.swapchain, m.index)
    elif isinstance(m, EndFrame):
        body = _END_HEAD.pack(m.frameId, m.displayTime, len(m.layers), 0) + b"".join(_layer_bytes(x) for x in m.layers)
    elif isinstance(m, Welcome):
        body = _WELCOME.pack(m.version, m.flags, m.session, m.width, m.height, m.refreshNumerator, m.refreshDenominator,
                             m.quadWidth, m.quadHeight, *m.fov, m.scan, m.imageCount, 0, 0,
                             _fixed(m.colorName, SHM_NAME_BYTES, "colorName"), _fixed(m.depthName, SHM_NAME_BYTES, "depthName"),
                             _fixed(m.quadName, SHM_NAME_BYTES, "quadName"))
    elif isinstance(m, FrameTiming):
        body = _FRAME_TIMING.pack(m.frameId, m.predictedDisplayTime, m.predictedDisplayPeriod, m.wakeTime, m.shouldRender)
    elif isinstance(m, Location):
        body = _LOCATION.pack(m.time, *m.orientation, *m.position, m.flags)
    elif isinstance(m, ImageIndex):
        body = _IMAGE_INDEX.pack(m.swapchain, m.index)
    elif isinstance(m, Ok):
        body = _OK.pack(m.request)
    elif isinstance(m, Error):
        text = m.message.encode("utf-8")[:MAX_TEXT_BYTES]
        while text:  # never cut a UTF-8 sequence in half
            try:
                text.decode("utf-8")
                break
            except UnicodeDecodeError:
                text = text[:-1]
        body = _ERROR_HEAD.pack(m.code, m.field.encode("utf-8")[:MAX_NAME_BYTES]) + text
    else:  # Stats
        body = m.json.encode("utf-8")
        if len(body) > MAX_STATS_BYTES:
            raise ProtocolError("stats", f"at most {MAX_STATS_BYTES} bytes of JSON, got {len(body)}")
    return HEADER.pack(MAGIC, PROTOCOL_VERSION, int(t), len(body)) + body


# -- validation helpers ------------------------------------------------------------------------
def _time(v: int, where: str) -> int:
    if not 0 <= v < MAX_TIME_NS:
        raise ProtocolError(where, f"must be a time in [0, 2**62) ns, got {v}")
    return v


def _finite(values: tuple[float, ...], where: str) -> tuple[float, ...]:
    if not all(math.isfinite(v) for v in values):
        raise ProtocolError(where, f"must be finite numbers, got {values}")
    return values


def _quat(q: tuple[float, ...], where: str) -> tuple[float, float, float, float]:
    _finite(q, where)
    n = math.sqrt(sum(v * v for v in q))
    if not 0.99 <= n <= 1.01:
        raise ProtocolError(where, f"must be a unit quaternion (x, y, z, w), norm {n:.6g}")
    return tuple(v / n for v in q)  # type: ignore[return-value]


def _position(p: tuple[float, ...], where: str) -> tuple[float, float, float]:
    _finite(p, where)
    if any(abs(v) > MAX_POSITION_M for v in p):
        raise ProtocolError(where, f"components must be within +-{MAX_POSITION_M:g} m, got {p}")
    return p  # type: ignore[return-value]


def _fov(f: tuple[float, ...], where: str) -> tuple[float, float, float, float]:
    _finite(f, where)
    left, right, up, down = f
    lim = math.pi / 2
    if not (-lim < left < right < lim and -lim < down < up < lim):
        raise ProtocolError(where, f"need -pi/2 < angleLeft < angleRight < pi/2 and -pi/2 < angleDown < angleUp < pi/2 radians, got {f}")
    return f  # type: ignore[return-value]


def _flags(v: int, allowed: int, where: str) -> int:
    if v & ~allowed:
        raise ProtocolError(where, f"unknown flag bits 0x{v & ~allowed:x}")
    return v


def _view(raw: bytes, where: str, depth: bool) -> ProjectionView:
    vals = _VIEW.unpack(raw)
    q = _quat(vals[0:4], f"{where}.pose.orientation")
    p = _position(vals[4:7], f"{where}.pose.position")
    f = _fov(vals[7:11], f"{where}.fov")
    mn, mx, near, far = _finite(vals[11:15], f"{where}.depth")
    if depth:
        if (mn, mx) != (0.0, 1.0):
            raise ProtocolError(f"{where}.minDepth", f"only minDepth 0, maxDepth 1 are supported, got {mn}, {mx}", "unsupported")
        if not 0.0 < near < far <= 1e6:
            raise ProtocolError(f"{where}.nearZ", f"need 0 < nearZ < farZ <= 1e6 m, got {near}, {far}")
    return ProjectionView(q, p, f, mn, mx, near, far)


def _layer(raw: bytes, where: str) -> object:
    ltype, flags, index = _LAYER_HEAD.unpack_from(raw)
    if ltype == 1:
        _flags(flags, LAYER_HAS_DEPTH, f"{where}.flags")
        depth = bool(flags & LAYER_HAS_DEPTH)
        o = _LAYER_HEAD.size
        views = (_view(raw[o:o + _VIEW.size], f"{where}.views[0]", depth), _view(raw[o + _VIEW.size:o + 2 * _VIEW.size], f"{where}.views[1]", depth))
        if any(raw[o + 2 * _VIEW.size:]):
            raise ProtocolError(f"{where}.reserved", "must be zero")
        return ProjectionLayer(index, views, depth)
    if ltype == 2:
        _flags(flags, 0, f"{where}.flags")
        vals = _QUAD_BODY.unpack_from(raw, _LAYER_HEAD.size)
        q = _quat(vals[0:4], f"{where}.pose.orientation")
        p = _position(vals[4:7], f"{where}.pose.position")
        w, h = _finite(vals[7:9], f"{where}.size")
        if not (0 < w <= MAX_QUAD_SIZE_M and 0 < h <= MAX_QUAD_SIZE_M):
            raise ProtocolError(f"{where}.size", f"must be in (0, {MAX_QUAD_SIZE_M:g}] m, got {w}, {h}")
        if vals[9] not in (0, 1, 2):
            raise ProtocolError(f"{where}.eyeVisibility", f"must be 0 (both), 1 (left) or 2 (right), got {vals[9]}")
        if any(raw[_LAYER_HEAD.size + _QUAD_BODY.size:]):
            raise ProtocolError(f"{where}.reserved", "must be zero")
        return QuadLayer(index, q, p, (w, h), vals[9])
    raise ProtocolError(f"{where}.layerType", f"must be 1 (projection) or 2 (quad), got {ltype}")


def decode(header: Header, payload: bytes, peer: str = "peer") -> object:
    """The message object of a checked header and its payload; every field validated
    (ProtocolError naming ``peer`` and the field otherwise)."""
    t, n = header.type, len(payload)
    if n != header.length:
        raise ProtocolError(f"{peer}: payload", f"expected {header.length} bytes, got {n}")
    where = f"{peer}: {t.name}"
    if t is MessageType.HELLO:
        flags, reserved, qw, qh, name = _HELLO.unpack(payload)
        _flags(flags, HELLO_WANTS_DEPTH | HELLO_WANTS_QUADS, f"{where}.flags")
        if reserved:
            raise ProtocolError(f"{where}.reserved", "must be zero")
        if flags & HELLO_WANTS_QUADS:
            if not (1 <= qw <= 2048 and 1 <= qh <= 2048):
                raise ProtocolError(f"{where}.quadWidth", f"quad images must be 1..2048 px a side, got {qw}x{qh}")
        elif qw or qh:
            raise ProtocolError(f"{where}.quadWidth", "must be 0 without the quads flag")
        return Hello(_text(name, f"{where}.name"), flags, qw, qh)
    if t is MessageType.WAIT_FRAME:
        return WaitFrame()
    if t is MessageType.STATS_REQUEST:
        return StatsRequest()
    if t is MessageType.BYE:
        return Bye()
    if t is MessageType.LOCATE:
        return Locate(_time(_LOCATE.unpack(payload)[0], f"{where}.time"))
    if t is MessageType.ACQUIRE:
        (sc,) = _ACQUIRE.unpack(payload)
        if sc not in (SWAPCHAIN_PROJECTION, SWAPCHAIN_QUAD):
            raise ProtocolError(f"{where}.swapchain", f"must be 0 (projection) or 1 (quad), got {sc}")
        return Acquire(sc)
    if t is MessageType.RELEASE:
        sc, index = _RELEASE.unpack(payload)
        if sc not in (SWAPCHAIN_PROJECTION, SWAPCHAIN_QUAD):
            raise ProtocolError(f"{where}.swapchain", f"must be 0 (projection) or 1 (quad), got {sc}")
        return Release(sc, index)
    if t is MessageType.END_FRAME:
        frame_id, display_time, count, reserved = _END_HEAD.unpack_from(payload)
        layers_bytes = n - _END_HEAD.size
        if count != layers_bytes // LAYER_SIZE:
            raise ProtocolError(f"{where}.layerCount", f"says {count} layers, the payload holds {layers_bytes // LAYER_SIZE}")
        if reserved:
            raise ProtocolError(f"{where}.reserved", "must be zero")
        _time(display_time, f"{where}.displayTime")
        layers = tuple(_layer(payload[_END_HEAD.size + i * LAYER_SIZE:_END_HEAD.size + (i + 1) * LAYER_SIZE], f"{where}.layers[{i}]") for i in range(count))
        projections = [x for x in layers if isinstance(x, ProjectionLayer)]
        if len(projections) != 1 or not isinstance(layers[0], ProjectionLayer):
            raise ProtocolError(f"{where}.layers", "the first layer, and only it, must be the projection layer")
        return EndFrame(frame_id, display_time, layers)
    if t is MessageType.WELCOME:
        v = _WELCOME.unpack(payload)
        version, flags, session, w, h, num, den, qw, qh = v[:9]
        fov = tuple(v[9:17])
        scan, count = v[17], v[18]
        if version != PROTOCOL_VERSION:
            raise ProtocolError(f"{where}.version", f"expected {PROTOCOL_VERSION}, got {version}", "unsupported")
        if not (1 <= w <= 65536 and 1 <= h <= 65536 and num > 0 and den > 0 and 1 <= count <= 16 and scan in SCAN_CODES.values()):
            raise ProtocolError(where, "display fields out of range")
        _fov(fov[:4], f"{where}.fov[0]")
        _fov(fov[4:], f"{where}.fov[1]")
        return Welcome(session, w, h, num, den, fov, scan, count, qw, qh,
                       _text(v[21], f"{where}.colorName"), _text(v[22], f"{where}.depthName"), _text(v[23], f"{where}.quadName"), version, flags)
    if t is MessageType.FRAME_TIMING:
        fid, pdt, period, wake, should = _FRAME_TIMING.unpack(payload)
        return FrameTiming(fid, _time(pdt, f"{where}.predictedDisplayTime"), period, _time(wake, f"{where}.wakeTime"), should)
    if t is MessageType.LOCATION:
        v = _LOCATION.unpack(payload)
        return Location(v[0], tuple(v[1:5]), tuple(v[5:8]), v[8])
    if t is MessageType.IMAGE_INDEX:
        return ImageIndex(*_IMAGE_INDEX.unpack(payload))
    if t is MessageType.OK:
        return Ok(_OK.unpack(payload)[0])
    if t is MessageType.ERROR:
        code, fld = _ERROR_HEAD.unpack_from(payload)
        return Error(code, fld.rstrip(b"\0").decode("utf-8", "replace"), payload[_ERROR_HEAD.size:].decode("utf-8", "replace"))
    if t is MessageType.STATS:
        try:
            return Stats(payload.decode("utf-8"))
        except UnicodeDecodeError:
            raise ProtocolError(f"{where}.json", "not UTF-8") from None
    raise ProtocolError(where, "unhandled type")  # pragma: no cover - every type is above
