"""One client of the daemon: its swapchains in shared memory, its image states and its frames.

Image states of a swapchain: ``free`` → ACQUIRE → ``acquired`` → RELEASE → ``ready`` →
END_FRAME → the compositor uploads it at once (GPU textures; the shared memory is read in place,
no copy on the socket) → ``free``. A request out of that order is a protocol error: the client
gets an ERROR and is dropped.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from warp import protocol as P
from warp.daemon.wire import Connection
from warp.shm import SharedImages

__all__ = ["Session", "IMAGE_COUNT", "FrameGrant"]

IMAGE_COUNT = 3


@dataclass
class FrameGrant:
    """A frame the daemon told the client about (FRAME_TIMING): its id, target vsync index,
    predicted display time, when the answer was given (the frame's start, for content age) and
    the ``wakeTime`` it gave (ns; the client's work is timed from there)."""

    frame_id: int
    vsync_index: int
    display_ns: int
    issued_ns: int
    wake_ns: int = -1


@dataclass
class Session:
    conn: Connection
    id: int
    pid: int
    uid: int
    name: str = ""
    hello: P.Hello | None = None
    color: SharedImages | None = None
    depth: SharedImages | None = None
    quad: SharedImages | None = None
    states: dict = field(default_factory=dict)        # (swapchain, index) -> "free" | "acquired" | "ready"
    grants: dict = field(default_factory=dict)        # frame id -> FrameGrant (not yet ended)
    next_frame_id: int = 1
    last_vsync_index: int = -1
    app_time_ns: float = 0.0                          # EWMA: wait returned (max(answer, wakeTime)) -> END_FRAME
    frames_ended: int = 0

    @property
    def peer(self) -> str:
        return self.conn.peer

    def images(self, swapchain: int) -> SharedImages | None:
        return self.color if swapchain == P.SWAPCHAIN_PROJECTION else self.quad

    def acquire(self, swapchain: int) -> int:
        if self.images(swapchain) is None:
            raise P.ProtocolError(f"{self.peer}: ACQUIRE.swapchain", f"swapchain {swapchain} was not created (HELLO flags)", "state")
        for i in range(IMAGE_COUNT):
            if self.states.get((swapchain, i), "free") == "free":
                self.states[(swapchain, i)] = "acquired"
                return i
        raise P.ProtocolError(f"{self.peer}: ACQUIRE", f"all {IMAGE_COUNT} images of swapchain {swapchain} are acquired or not yet submitted", "busy")

    def release(self, swapchain: int, index: int) -> None:
        if not 0 <= index < IMAGE_COUNT or self.states.get((swapchain, index), "free") != "acquired":
            raise P.ProtocolError(f"{self.peer}: RELEASE.index", f"image {index} of swapchain {swapchain} is not acquired", "state")
        self.states[(swapchain, index)] = "ready"

    def check_ready(self, swapchain: int, index: int, where: str) -> None:
        if not 0 <= index < IMAGE_COUNT or self.states.get((swapchain, index), "free") != "ready":
            raise P.ProtocolError(f"{self.peer}: {where}", f"image {index} of swapchain {swapchain} was not acquired and released", "state")

    def consumed(self, swapchain: int, index: int) -> None:
        self.states[(swapchain, index)] = "free"

    def close(self) -> None:
        """Close the socket and unlink this session's shared memory (idempotent)."""
        self.conn.close()
        for seg in (self.color, self.depth, self.quad):
            if seg is not None:
                seg.close()
        self.color = self.depth = self.quad = None
