"""An emulated network link, applied in-process to the messages of a real socket (no root, no
``tc netem``): ``warpd serve --net-delay-ms MS --net-jitter-ms MS --loss P``.

Each message handed to a :class:`Link` at ``now`` is either lost (probability ``loss``) or
released ``delay + jitter`` later, jitter drawn uniformly in [-jitter, +jitter] (clipped so a
message is never released before it was handed over), and never before the message ahead of it:
one direction of a stream keeps its order, as a TCP connection does. Loss is a skip, as on a
datagram link like ALVR's (the frame or pose never arrives; the receiver asks for a keyframe),
not a retransmission.

Pure bookkeeping: *now* is passed in, the draws come from the ``numpy.random.Generator`` given;
the relay process (warp.stream.relay) holds the messages until their time.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from warp.errors import WarpError

__all__ = ["LinkSpec", "Link"]


@dataclass(frozen=True)
class LinkSpec:
    """One direction's emulation: ``delay_ns``, ``jitter_ns`` (uniform ±), ``loss`` (0..1)."""

    delay_ns: int = 0
    jitter_ns: int = 0
    loss: float = 0.0

    @staticmethod
    def from_ms(delay_ms: float, jitter_ms: float, loss: float) -> "LinkSpec":
        for name, v, hi in (("--net-delay-ms", delay_ms, 10_000), ("--net-jitter-ms", jitter_ms, 10_000), ("--loss", loss, 1)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v <= hi):
                raise WarpError(name, f"must be within 0..{hi}, got {v!r}")
        if loss >= 1:
            raise WarpError("--loss", "must be below 1 (1 loses everything)")
        return LinkSpec(round(delay_ms * 1e6), round(jitter_ms * 1e6), float(loss))

    @property
    def active(self) -> bool:
        return bool(self.delay_ns or self.jitter_ns or self.loss)


class Link:
    """One direction of an emulated link: :meth:`send` hands a message over at ``now``;
    :meth:`due` gives the messages released by ``now``; :meth:`next_release_ns` when the next
    one is (None: none waiting)."""

    def __init__(self, spec: LinkSpec, rng: np.random.Generator) -> None:
        self.spec, self._rng = spec, rng
        self._queue: deque[tuple[int, object]] = deque()
        self._last_release = -(1 << 62)
        self.sent = self.lost = 0

    def send(self, now_ns: int, message: object, lossy: bool = True) -> int | None:
        """Hand ``message`` over at ``now_ns``; returns its release time, or None when lost
        (never when not ``lossy``)."""
        s = self.spec
        self.sent += 1
        if lossy and s.loss and self._rng.random() < s.loss:
            self.lost += 1
            return None
        jitter = int(round(self._rng.uniform(-s.jitter_ns, s.jitter_ns))) if s.jitter_ns else 0
        release = max(now_ns + max(0, s.delay_ns + jitter), self._last_release)
        self._last_release = release
        self._queue.append((release, message))
        return release

    def due(self, now_ns: int) -> list[tuple[int, object]]:
        """(release time, message) of every message released at or before ``now_ns``, in order."""
        out = []
        q = self._queue
        while q and q[0][0] <= now_ns:
            out.append(q.popleft())
        return out

    def next_release_ns(self) -> int | None:
        return self._queue[0][0] if self._queue else None

    def __len__(self) -> int:
        return len(self._queue)
