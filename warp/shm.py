"""POSIX shared memory for swapchain images: the daemon creates, the client maps, nobody copies.

A segment is a file in ``/dev/shm`` (what ``shm_open(3)`` opens on Linux; Python 3.11's
``multiprocessing.shared_memory`` is not used because its resource tracker unlinks a segment
when any process that attached to it exits). The daemon creates each segment exclusively with
mode 0600 under an unguessable name (``m2p-warpd-<pid>-<random>-<plane>``), sizes it, maps it and
unlinks it when the session ends; a client opens it by the name it got in ``WELCOME`` and maps
it. Images are numpy views straight onto the mapping: ``colour (images, 2 eyes, H, W, 4)`` uint8
sRGB and ``depth (images, 2, H, W)`` float32 window depth, row 0 = the top scanline.
"""

from __future__ import annotations

import mmap
import os
import re
import secrets
from pathlib import Path

import numpy as np

from warp.errors import WarpError

__all__ = ["SHM_DIR", "NAME_PREFIX", "SharedImages", "new_name", "leaked_segments", "check_name"]

SHM_DIR = Path("/dev/shm")
NAME_PREFIX = "m2p-warpd-"
_NAME = re.compile(r"m2p-warpd-[0-9]+-[0-9a-f]{16}-(color|depth|quad)")


def new_name(plane: str) -> str:
    """A fresh unguessable segment name for ``plane`` (color, depth, quad) of this process."""
    return f"{NAME_PREFIX}{os.getpid()}-{secrets.token_hex(8)}-{plane}"


def check_name(name: str, where: str = "shared memory") -> str:
    """``name`` if it is a warpd segment name (so a client never opens an arbitrary file)."""
    if not _NAME.fullmatch(name):
        raise WarpError(where, f"not a warpd shared-memory name: {name!r}")
    return name


def leaked_segments(pid: int | None = None) -> list[str]:
    """Names of warpd segments present in /dev/shm (of daemon ``pid`` when given)."""
    prefix = NAME_PREFIX + (f"{pid}-" if pid is not None else "")
    try:
        return sorted(p.name for p in SHM_DIR.iterdir() if p.name.startswith(prefix))
    except FileNotFoundError:
        return []


class SharedImages:
    """One shared-memory segment holding ``count`` images of ``shape`` (per image) and ``dtype``.

    ``SharedImages.create(...)`` (the daemon: creates and owns; ``close()`` unlinks) or
    ``SharedImages.open(name, ...)`` (a client: maps an existing segment; ``close()`` unmaps).
    ``array`` is a (count, *shape) view onto the mapping; ``image(i)`` one image.
    """

    def __init__(self, name: str, count: int, shape: tuple[int, ...], dtype: str, fd: int, owner: bool) -> None:
        self.name, self.count, self.shape, self.dtype, self.owner = name, count, tuple(shape), np.dtype(dtype), owner
        self.nbytes = int(count * int(np.prod(shape)) * self.dtype.itemsize)
        try:
            self._map = mmap.mmap(fd, self.nbytes, mmap.MAP_SHARED, mmap.PROT_READ | mmap.PROT_WRITE)
        finally:
            os.close(fd)  # the mapping keeps the memory; no descriptor is held
        self.array = np.ndarray((count, *self.shape), dtype=self.dtype, buffer=self._map)
        self._closed = False

    @classmethod
    def create(cls, plane: str, count: int, shape: tuple[int, ...], dtype: str) -> "SharedImages":
        name = new_name(plane)
        nbytes = int(count * int(np.prod(shape)) * np.dtype(dtype).itemsize)
        if nbytes <= 0:
            raise WarpError("shared memory", f"empty image set {count} x {shape}")
        path = SHM_DIR / name
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
        except OSError as err:
            raise WarpError(f"shared memory {path}", err.strerror or str(err)) from None
        try:
            os.ftruncate(fd, nbytes)
        except OSError as err:
            os.close(fd)
            path.unlink(missing_ok=True)
            raise WarpError(f"shared memory {path}", f"cannot size to {nbytes} bytes: {err.strerror}") from None
        try:
            return cls(name, count, shape, dtype, fd, owner=True)
        except (OSError, ValueError) as err:
            path.unlink(missing_ok=True)
            raise WarpError(f"shared memory {path}", str(err)) from None

    @classmethod
    def open(cls, name: str, count: int, shape: tuple[int, ...], dtype: str) -> "SharedImages":
        check_name(name)
        path = SHM_DIR / name
        try:
            fd = os.open(path, os.O_RDWR | os.O_NOFOLLOW | os.O_CLOEXEC)
        except OSError as err:
            raise WarpError(f"shared memory {path}", err.strerror or str(err)) from None
        size = os.fstat(fd).st_size
        want = int(count * int(np.prod(shape)) * np.dtype(dtype).itemsize)
        if size != want:
            os.close(fd)
            raise WarpError(f"shared memory {path}", f"is {size} bytes, expected {want}")
        return cls(name, count, shape, dtype, fd, owner=False)

    def image(self, index: int) -> np.ndarray:
        """Image ``index`` as a view (no copy)."""
        return self.array[index]

    def close(self) -> None:
        """Unmap (and unlink, for the owner); idempotent."""
        if self._closed:
            return
        self._closed = True
        self.array = None  # type: ignore[assignment]
        try:
            self._map.close()
        except BufferError:  # a view is still alive somewhere: the mapping goes with it
            pass
        if self.owner:
            (SHM_DIR / self.name).unlink(missing_ok=True)

    def __enter__(self) -> "SharedImages":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
