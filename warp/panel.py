"""What a panel shows when warps can be late: the one rule of m2p, for the daemon and the model.

**The rule.** A scan segment (the whole refresh, or one band with continuous warp) shows the
newest image whose warp of that segment was complete by the segment's deadline (the vsync; with
bands, the band's first scanout). A warp that missed its deadline is not lost: its image is on
screen from the first later deadline it was complete by (unless a newer image was complete by
then too), and the pose-to-photon of those lines counts from that image's own pose sample.

:func:`newest_done` is the rule; ``warpd serve`` applies it as it goes (:class:`Panel`, one
refresh at a time, on the monotonic clock) and the simulator over a whole event log
(``latency.shown.Showing``, on simpy's clock). Times are int ns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Completions", "newest_done", "Image", "Panel", "SAMPLED_LINES", "SHOWN",
           "NEW", "REWARP", "REPEAT", "BLACK", "NONE"]

SAMPLED_LINES = 33
"""Scan positions sampled per refresh (evenly spaced) by the daemon's records."""
SHOWN = ("new", "rewarp", "repeat", "black", "none")
"""What the panel can show at a vsync (the ``shown`` column; its code is the index)."""
NEW, REWARP, REPEAT, BLACK, NONE = range(5)


class Completions:
    """Images in the order they were produced (index 0 oldest), each complete at ``done_ns[i]``
    (int ns; -1 or less: never complete). :meth:`newest` applies the rule."""

    def __init__(self, done_ns) -> None:
        done = np.asarray(done_ns, dtype=np.int64).ravel()
        ok = np.flatnonzero(done >= 0)
        order = ok[np.argsort(done[ok], kind="stable")]
        self._done = done[order]
        # the newest (highest) index among the images complete by each sorted time
        self._newest = np.maximum.accumulate(order) if order.size else order

    def newest(self, t_ns) -> np.ndarray:
        """Index of the newest image complete by each deadline ``t_ns`` (done <= t), -1: none;
        the shape of ``t_ns``."""
        t = np.asarray(t_ns, dtype=np.int64)
        k = np.searchsorted(self._done, t, side="right") - 1
        if self._newest.size == 0:
            return np.full(t.shape, -1, np.int64)
        return np.where(k >= 0, self._newest[np.maximum(k, 0)], -1)


def newest_done(done_ns, t_ns) -> np.ndarray:
    """The rule once: index of the newest image (``done_ns`` in production order) complete by
    each deadline ``t_ns``, -1 where none was (:class:`Completions` to ask many times)."""
    return Completions(done_ns).newest(t_ns)


@dataclass(slots=True)
class Image:
    """An image the warp produced: what it shows (``kind``: NEW, REWARP, BLACK or NONE), the
    client ``frame`` (-1 none), the pose sample of each sampled line (``samples``, ns), when it
    was complete (``done``, ns) and when its client was answered (``issued``, -1 none)."""

    kind: int
    frame: int
    samples: np.ndarray
    done: int
    issued: int = -1
    faded: bool = False
    pixels: np.ndarray | None = None     # what it looks like, when a sink needs it


class Panel:
    """What the panel shows at each vsync, by :func:`newest_done`: feed it each refresh
    (:meth:`refresh`); it returns the rows of every vsync up to and including that refresh's
    (vsyncs the loop skipped are repeats, showing the newest image complete by them).

    The deadline of a vsync's image is the vsync; a refresh's own image is judged by the loop
    (its warp, or a band of it, done after its deadline: ``late_lines``). Late lines show the
    image on screen before; the late image waits (``pending``) until a later vsync it was
    complete by."""

    def __init__(self, unexplained_cause: int = -1) -> None:
        self.front: Image | None = None      # the newest image complete by the last vsync seen
        self.pending: list[Image] = []       # complete after their vsync, newest last
        self.last_n: int | None = None
        self.shown_frame = -1                # the client frame at the last vsync returned
        # the cause given to a skipped vsync after a refresh that was itself on time
        self.unexplained_cause = unexplained_cause
        self._skip_cause = unexplained_cause

    def _advance(self, t_ns: int) -> None:
        """Put on screen the newest image complete by ``t_ns`` (the rule)."""
        if not self.pending:
            return
        front = [self.front] if self.front is not None else []
        i = int(newest_done([im.done for im in front + self.pending], t_ns)) - len(front)
        if i < 0:                            # nothing complete, or the front is still the newest
            return
        self.front, self.pending = self.pending[i], self.pending[i + 1:]

    def refresh(self, n: int, clock, image: Image, late_lines: np.ndarray | None, cause: int) -> list[tuple[int, int, Image, np.ndarray, int]]:
        """Refresh ``n`` of ``clock`` produced ``image``; ``late_lines`` (bool per sampled line, or
        None) are the lines its warp did not have ready at their scanout (all of them: the warp
        missed the vsync), ``cause`` the miss's cause. Returns (n, shown code, image on screen,
        the pose sample per sampled line, miss cause or -1) per vsync."""
        out = []
        if self.last_n is not None:
            for k in range(self.last_n + 1, n):
                self._advance(clock.time(k))
                out.append(self._repeat(k, self._skip_cause))
        if out:
            self.shown_frame = out[-1][2].frame
        self._advance(clock.time(n))
        if image.kind in (NEW, REWARP):   # new: a client frame the panel did not show before
            # (a late image this one supersedes before its first scanout was never on screen)
            image.kind = NEW if self.shown_frame != image.frame else REWARP
        if late_lines is None or not late_lines.any():
            self.front, self.pending = image, []
            out.append((n, image.kind, image, image.samples, -1))
            self._skip_cause = self.unexplained_cause
        else:
            before = self._repeat(n, cause)
            samples = np.where(late_lines, before[3], image.samples) if not late_lines.all() else before[3]
            shown = image if not late_lines.all() else before[2]
            out.append((n, REPEAT, shown, samples, cause))
            self.pending.append(image)
            self._skip_cause = cause
        self.shown_frame = out[-1][2].frame
        self.last_n = n
        return out

    def _repeat(self, n: int, cause: int) -> tuple[int, int, Image, np.ndarray, int]:
        f = self.front
        if f is None:   # nothing complete yet: the panel is dark, no pose drew it
            f = Image(NONE, -1, np.full(SAMPLED_LINES, -1, np.int64), -1)
        return (n, REPEAT, f, f.samples, cause)
