"""The Python client of ``warpd serve``, shaped like OpenXR's frame loop::

    with WarpClient.connect(name="my app") as c:          # xrCreateSession: display + swapchains
        while True:
            state = c.wait_frame()                        # xrWaitFrame (sleeps until wakeTime)
            head = c.locate(state.predictedDisplayTime)   # xrLocateViews: the predicted head pose
            i = c.acquire()                               # xrAcquire/WaitSwapchainImage
            c.color(i)[eye][...] = rendered_rgba          # write straight into shared memory
            c.release(i)                                  # xrReleaseSwapchainImage
            c.end_frame(state, i, views)                  # xrEndFrame: projection layer (+ quads)

Images are numpy views onto the daemon's shared memory (colour ``(2, H, W, 4)`` uint8 sRGB, left
eye first, row 0 = top; depth ``(2, H, W)`` float32 window depth); only a few hundred bytes of
metadata go through the socket per frame. Errors are :class:`ClientError` (a WarpError): the
daemon's ERROR message, a refused connection, a closed socket.
"""

from __future__ import annotations

import socket
import time
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from devices.pose import Pose
from warp import protocol as P
from warp.errors import WarpError
from warp.eye import IPD_M, Fov, eye_pose
from warp.shm import SharedImages

__all__ = ["WarpClient", "ClientError", "FrameState", "View", "IPD_M", "eye_views", "window_depth"]

class ClientError(WarpError):
    """The daemon refused or dropped this client, or the socket failed."""


@dataclass(frozen=True, slots=True)
class FrameState:
    """XrFrameState: ``frameId``, ``predictedDisplayTime`` (ns), ``predictedDisplayPeriod`` (ns),
    ``wakeTime`` (ns: when the daemon wants the frame started), ``shouldRender``."""

    frameId: int
    predictedDisplayTime: int
    predictedDisplayPeriod: int
    wakeTime: int
    shouldRender: bool


@dataclass(frozen=True, slots=True)
class View:
    """One eye's XrCompositionLayerProjectionView: world-from-eye pose and fov."""

    pose: Pose
    fov: Fov


def eye_views(head: Pose, fov: Fov | tuple[Fov, Fov]) -> tuple[View, View]:
    """The two eye views of a world-from-head pose (eyes -/+ IPD/2 along the head's +X)."""
    fovs = fov if isinstance(fov, tuple) else (fov, fov)
    return View(eye_pose(head, 0), fovs[0]), View(eye_pose(head, 1), fovs[1])


def window_depth(linear_m: np.ndarray, near_m: float, far_m: float) -> np.ndarray:
    """Linear depth (metres along -Z) → OpenGL window depth in [0, 1] for near/far planes (the
    inverse of warp.eye.linear_depth_from_window)."""
    z = np.clip(np.asarray(linear_m, dtype=np.float64), near_m, far_m)
    ndc = ((far_m + near_m) - 2.0 * near_m * far_m / z) / (far_m - near_m)
    return ((ndc + 1.0) / 2.0).astype(np.float32)


def _connect(socket_path: str | Path | None, timeout_s: float) -> tuple[socket.socket, Path]:
    """A stream socket connected to the daemon at ``socket_path`` (default: the daemon's default
    path), with ``timeout_s`` on every operation; a one-line ClientError when nobody listens."""
    from warp.daemon.wire import default_socket_path

    path = Path(socket_path) if socket_path is not None else default_socket_path()
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout_s)
    try:
        s.connect(str(path))
    except OSError as err:
        s.close()
        raise ClientError(str(path), f"cannot connect: {err.strerror or err} (is 'warpd serve' running?)") from None
    return s, path


class WarpClient:
    """A connection to the daemon (see the module docstring). ``connect`` sends HELLO and maps the
    swapchains; ``close`` says BYE and unmaps them."""

    def __init__(self, sock: socket.socket, welcome: P.Welcome, depth: bool, quad: tuple[int, int] | None, peer: str) -> None:
        self.sock, self.welcome, self.peer = sock, welcome, peer
        w = welcome
        self.width, self.height = w.width, w.height
        self.refresh_hz = Fraction(w.refreshNumerator, w.refreshDenominator)
        self.fov = (Fov(*w.fov[:4]), Fov(*w.fov[4:]))
        self.scan_direction = {v: k for k, v in P.SCAN_CODES.items()}[w.scan]
        self._color = SharedImages.open(w.colorName, w.imageCount, (2, w.height, w.width, 4), "u1")
        self._depth = SharedImages.open(w.depthName, w.imageCount, (2, w.height, w.width), "<f4") if depth else None
        self._quad = SharedImages.open(w.quadName, w.imageCount, (w.quadHeight, w.quadWidth, 4), "u1") if quad else None
        self._closed = False

    # -- connection ----------------------------------------------------------------------------------
    @classmethod
    def connect(cls, socket_path: str | Path | None = None, *, name: str = "client", depth: bool = False,
                quad_size: tuple[int, int] | None = None, timeout_s: float = 5.0) -> "WarpClient":
        s, path = _connect(socket_path, timeout_s)
        flags = (P.HELLO_WANTS_DEPTH if depth else 0) | (P.HELLO_WANTS_QUADS if quad_size else 0)
        qw, qh = quad_size or (0, 0)
        try:
            _send(s, P.Hello(name, flags, qw, qh), str(path))
            welcome = _expect(s, P.Welcome, str(path))
            return cls(s, welcome, depth, quad_size, str(path))
        except BaseException:
            s.close()
            raise

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            _send(self.sock, P.Bye(), self.peer)
        except ClientError:
            pass
        self.sock.close()
        for seg in (self._color, self._depth, self._quad):
            if seg is not None:
                seg.close()

    def __enter__(self) -> "WarpClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _call(self, msg: object, reply: type) -> object:
        _send(self.sock, msg, self.peer)
        return _expect(self.sock, reply, self.peer)

    # -- the frame loop ----------------------------------------------------------------------------
    def wait_frame(self, sleep: bool = True) -> FrameState:
        """xrWaitFrame: the frame's timing; sleeps until its ``wakeTime`` unless ``sleep`` is False."""
        ft = self._call(P.WaitFrame(), P.FrameTiming)
        if sleep:
            left = ft.wakeTime - time.monotonic_ns()
            if left > 0:
                time.sleep(left * 1e-9)
        return FrameState(ft.frameId, ft.predictedDisplayTime, ft.predictedDisplayPeriod, ft.wakeTime, bool(ft.shouldRender))

    def locate(self, t_ns: int) -> Pose:
        """The head pose (world from head) the daemon predicts for ``t_ns``."""
        loc = self._call(P.Locate(int(t_ns)), P.Location)
        return Pose(loc.orientation, loc.position)

    def acquire(self, swapchain: int = P.SWAPCHAIN_PROJECTION) -> int:
        return self._call(P.Acquire(swapchain), P.ImageIndex).index

    def color(self, index: int) -> np.ndarray:
        """(2, H, W, 4) uint8 view of projection image ``index`` (write your eyes here)."""
        return self._color.image(index)

    def depth(self, index: int) -> np.ndarray:
        if self._depth is None:
            raise ClientError(self.peer, "connected without depth (connect(depth=True))")
        return self._depth.image(index)

    def quad_image(self, index: int) -> np.ndarray:
        if self._quad is None:
            raise ClientError(self.peer, "connected without quads (connect(quad_size=(w, h)))")
        return self._quad.image(index)

    def release(self, index: int, swapchain: int = P.SWAPCHAIN_PROJECTION) -> None:
        self._call(P.Release(swapchain, index), P.Ok)

    def end_frame(self, state: FrameState, index: int, views: tuple[View, View], *, depth: tuple[float, float] | None = None,
                  quads: tuple[P.QuadLayer, ...] = ()) -> None:
        """xrEndFrame with a projection layer (image ``index``, the views it was rendered with;
        ``depth`` = (nearZ, farZ) when the depth plane holds this frame's window depth) and
        head-locked quads."""
        near, far = depth if depth is not None else (0.05, 100.0)
        pviews = tuple(P.ProjectionView(v.pose.orientation, v.pose.position, (v.fov.left, v.fov.right, v.fov.up, v.fov.down), 0.0, 1.0, near, far) for v in views)
        layer = P.ProjectionLayer(index, pviews, depth is not None)
        self._call(P.EndFrame(state.frameId, state.predictedDisplayTime, (layer, *quads)), P.Ok)

    def stats(self) -> dict:
        import json

        return json.loads(self._call(P.StatsRequest(), P.Stats).json)


def request_stats(socket_path: str | Path | None = None, timeout_s: float = 2.0) -> dict:
    """The daemon's last-second summary without opening a session (``warpd stats``)."""
    import json

    s, path = _connect(socket_path, timeout_s)
    try:
        _send(s, P.StatsRequest(), str(path))
        reply = _expect(s, P.Stats, str(path))
        _send(s, P.Bye(), str(path))
        return json.loads(reply.json)
    finally:
        s.close()


def _send(sock: socket.socket, msg: object, peer: str) -> None:
    try:
        sock.sendall(P.encode(msg))
    except OSError as err:
        raise ClientError(peer, f"the daemon closed the connection ({err.strerror or err})") from None


def _recv_exact(sock: socket.socket, n: int, peer: str) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        try:
            chunk = sock.recv(n - len(buf))
        except socket.timeout:
            raise ClientError(peer, "the daemon did not answer in time") from None
        except OSError as err:
            raise ClientError(peer, f"socket error: {err.strerror or err}") from None
        if not chunk:
            raise ClientError(peer, "the daemon closed the connection")
        buf += chunk
    return bytes(buf)


def _expect(sock: socket.socket, reply: type, peer: str) -> object:
    header = P.check_header(_recv_exact(sock, P.HEADER_SIZE, peer), "daemon")
    msg = P.decode(header, _recv_exact(sock, header.length, peer), "daemon")
    if isinstance(msg, P.Error):
        raise ClientError(f"{peer}: {msg.field}" if msg.field else peer, f"the daemon dropped this client: {msg.message}")
    if not isinstance(msg, reply):
        raise ClientError(peer, f"expected {reply.__name__}, got {type(msg).__name__}")
    return msg
