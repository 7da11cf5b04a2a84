"""A POSIX shared-memory ring of tracker snapshots: one writer process publishes, the refresh loop
reads the newest without any lock and without waiting for a thread of its own process.

Why a ring in shared memory: moderngl holds the interpreter lock through every GL call and
``finish``, so a tracker *thread* of the daemon cannot run during a warp and the pose the warp
uses is up to a warp time older than it needs to be. A tracker in its own process
(:mod:`warp.daemon.tracker_process`) keeps its sample rate whatever the loop does, and the loop
picks its newest snapshot up in a few microseconds.

Layout of ``/dev/shm/NAME`` (little-endian; created 0600 by the reader, which unlinks it):

* a 512-byte header (:data:`HEADER`): magic ``M2PR``, version, slot count, slot size, the
  number of snapshots published so far (``count``; the newest is in slot ``(count - 1) %
  slots``), the writer's status (:data:`STARTING`, :data:`RUNNING`, :data:`ENDED`,
  :data:`FAILED`), the pose history's extrapolation horizon (ns), counters of the source's
  events (unplugged, reconnected, dropped, info), the writer's pid and its error line (UTF-8);
* ``slots`` slots (:data:`SLOT`): ``seq`` (the publication number, 0 while being written), the
  newest sample's time and the previous one's (ns, the source clock), its arrival (host
  monotonic ns), the samples and rejected counts, the two history rows (11 float64 each, as
  :class:`devices.history.NewestPoses` keeps them) and a CRC-32 of all of it but ``seq``.

A seqlock with a checksum: the writer zeroes ``seq``, writes the payload and its CRC, sets
``seq`` to the publication number and then ``count``. A reader copies the newest slot and
accepts it only when its ``seq`` is the ``count`` it read and the CRC matches, so a copy torn
by a concurrent write (the writer lapped the ring, or stores seen out of order) is refused, not
used; it then tries again, up to :data:`READ_TRIES` times, never waiting.
"""

from __future__ import annotations

import mmap
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from devices.history import NewestPoses
from warp.errors import WarpError

__all__ = ["PoseRing", "RingSnapshot", "HEADER", "SLOT", "STARTING", "RUNNING", "ENDED", "FAILED",
           "EVENT_KINDS", "READ_TRIES", "SHM_DIR"]

SHM_DIR = Path("/dev/shm")
MAGIC = b"M2PR"
VERSION = 1
HEADER = struct.Struct("<4sIIIQiiq4Qq256s")
HEADER_SIZE = 512
SLOT = struct.Struct("<QqqqQQ22dI4x")
SLOTS = 64
READ_TRIES = 4
STARTING, RUNNING, ENDED, FAILED = 0, 1, 2, 3
EVENT_KINDS = ("unplugged", "reconnected", "dropped", "info")
_ROW = 11
_COUNT_AT = 16          # offset of ``count`` in the header
_STATUS_AT = 24         # offset of ``status``
_EVENTS_AT = 40         # offset of the event counters
_PID_AT = 72
_ERROR_AT = 80

assert HEADER.size <= HEADER_SIZE
assert struct.calcsize("<4sIII") == _COUNT_AT and struct.calcsize("<4sIIIQ") == _STATUS_AT
assert struct.calcsize("<4sIIIQiiq") == _EVENTS_AT and struct.calcsize("<4sIIIQiiq4Q") == _PID_AT


@dataclass(frozen=True, slots=True)
class RingSnapshot:
    """One published snapshot: ``newest`` (the two newest samples, as the tracker's own
    snapshot), ``arrival_ns`` (host clock), ``samples``, ``rejected`` and ``seq`` (its
    publication number)."""

    newest: NewestPoses
    arrival_ns: int
    samples: int
    rejected: int
    seq: int


class PoseRing:
    """The ring at ``/dev/shm/NAME``: :meth:`create` (the reader's side, which owns the file) or
    :meth:`attach` (the writer's side)."""

    def __init__(self, name: str, mm: mmap.mmap, path: Path, owner: bool) -> None:
        self.name, self._map, self.path, self.owner = name, mm, path, owner
        magic, version, slots, slot_size = struct.unpack_from("<4sIII", mm, 0)
        if magic != MAGIC or version != VERSION or slot_size != SLOT.size or slots < 2:
            raise WarpError(f"pose ring {path}", "not an m2p pose ring of this version")
        self.slots = slots
        self.rejected_reads = 0     # copies refused as torn (reader side)

    @classmethod
    def create(cls, name: str, slots: int = SLOTS, max_extrapolation_ns: int = 50_000_000) -> "PoseRing":
        """A new ring (the name must not exist yet), mode 0600."""
        path = SHM_DIR / name
        size = HEADER_SIZE + slots * SLOT.size
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
        except OSError as err:
            raise WarpError(f"pose ring {path}", err.strerror or str(err)) from None
        try:
            os.ftruncate(fd, size)
            mm = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        HEADER.pack_into(mm, 0, MAGIC, VERSION, slots, SLOT.size, 0, STARTING, 0, int(max_extrapolation_ns),
                         0, 0, 0, 0, 0, b"")
        return cls(name, mm, path, owner=True)

    @classmethod
    def attach(cls, name: str) -> "PoseRing":
        path = SHM_DIR / name
        try:
            fd = os.open(path, os.O_RDWR | os.O_NOFOLLOW | os.O_CLOEXEC)
        except OSError as err:
            raise WarpError(f"pose ring {path}", err.strerror or str(err)) from None
        try:
            mm = mmap.mmap(fd, os.fstat(fd).st_size)
        finally:
            os.close(fd)
        return cls(name, mm, path, owner=False)

    # -- the writer's side -------------------------------------------------------------------------
    def publish(self, newest: NewestPoses, arrival_ns: int, samples: int, rejected: int) -> int:
        """Publish a snapshot; returns its publication number."""
        seq = self.count + 1
        off = HEADER_SIZE + ((seq - 1) % self.slots) * SLOT.size
        last, prev = newest.last, newest.prev        # numpy rows or plain lists of 11 floats
        fields = (int(newest.t_ns), int(newest.prev_t_ns), int(arrival_ns), int(samples), int(rejected),
                  *(last.tolist() if hasattr(last, "tolist") else last), *(prev.tolist() if hasattr(prev, "tolist") else prev))
        payload = SLOT.pack(0, *fields, 0)[8:-8]
        crc = zlib.crc32(payload)
        struct.pack_into("<Q", self._map, off, 0)
        self._map[off + 8: off + SLOT.size] = payload + struct.pack("<I4x", crc)
        struct.pack_into("<Q", self._map, off, seq)
        struct.pack_into("<Q", self._map, _COUNT_AT, seq)
        return seq

    def set_status(self, status: int, error: str = "") -> None:
        if error:
            self._map[_ERROR_AT:_ERROR_AT + 256] = error.encode("utf-8", "replace")[:255].ljust(256, b"\0")
        struct.pack_into("<i", self._map, _STATUS_AT, status)

    def set_pid(self, pid: int) -> None:
        struct.pack_into("<q", self._map, _PID_AT, pid)

    def add_event(self, kind: str) -> None:
        i = EVENT_KINDS.index(kind) if kind in EVENT_KINDS else EVENT_KINDS.index("info")
        at = _EVENTS_AT + 8 * i
        struct.pack_into("<Q", self._map, at, struct.unpack_from("<Q", self._map, at)[0] + 1)

    # -- the reader's side -------------------------------------------------------------------------
    @property
    def count(self) -> int:
        return struct.unpack_from("<Q", self._map, _COUNT_AT)[0]

    @property
    def status(self) -> int:
        return struct.unpack_from("<i", self._map, _STATUS_AT)[0]

    @property
    def error(self) -> str:
        return bytes(self._map[_ERROR_AT:_ERROR_AT + 256]).split(b"\0", 1)[0].decode("utf-8", "replace")

    @property
    def max_extrapolation_ns(self) -> int:
        return struct.unpack_from("<q", self._map, 32)[0]

    def events(self) -> dict[str, int]:
        """The source's event counters (kind -> how many so far)."""
        return dict(zip(EVENT_KINDS, struct.unpack_from("<4Q", self._map, _EVENTS_AT)))

    def read(self) -> RingSnapshot | None:
        """The newest snapshot (None before the first, or when every try found a torn copy)."""
        for _ in range(READ_TRIES):
            n = self.count
            if n == 0:
                return None
            off = HEADER_SIZE + ((n - 1) % self.slots) * SLOT.size
            raw = bytes(self._map[off: off + SLOT.size])
            got = SLOT.unpack(raw)
            if got[0] != n or zlib.crc32(raw[8:-8]) != got[-1]:
                self.rejected_reads += 1
                continue
            t, prev_t, arrival, samples, rejected = got[1:6]
            rows = np.array(got[6:6 + 2 * _ROW], dtype=np.float64)
            newest = NewestPoses(t, rows[:_ROW], prev_t, rows[_ROW:], self.max_extrapolation_ns)
            return RingSnapshot(newest, arrival, samples, rejected, n)
        return None

    def close(self) -> None:
        """Unmap, and unlink the file when this side created it."""
        if self._map is not None:
            self._map.close()
            self._map = None
        if self.owner:
            self.path.unlink(missing_ok=True)
