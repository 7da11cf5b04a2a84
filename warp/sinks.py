"""Where ``warpd serve`` sends what the display showed, one image per refresh (both eyes side by
side, left eye on the left, RGBA8 sRGB, row 0 = top scanline):

* ``null``: nowhere (the GPU work is still waited for, so timings are real);
* ``png:DIR``: ``DIR/refresh-000000.png`` ... (each written atomically);
* ``video:FILE.mp4``: an H.264 (or MPEG-4 part 2, when libx264 is missing) video at the display's
  refresh rate, through PyAV; written to ``FILE.mp4.partial`` and renamed when closed;
* ``shm:NAME``: ``/dev/shm/NAME``, a 64-byte header (magic ``M2PS``, u32 width, u32 height,
  u64 sequence number of the newest complete image, i64 its vsync ns) then the image; the
  sequence is written after the pixels, so a reader that sees it change reads a whole image.

:func:`open_sink` parses the spec; every sink has ``needs_pixels``, ``write(refresh, vsync_ns,
image)`` and ``close()``. :func:`check_sink` checks a spec's path without creating anything, so
``warpd serve`` refuses a sink it could not write before its first refresh (one line, exit 2),
and :func:`check_output_file` does the same for any file a command will write.
"""

from __future__ import annotations

import mmap
import os
import re
import struct
from fractions import Fraction
from pathlib import Path

import numpy as np

from warp.errors import WarpError

__all__ = ["open_sink", "check_sink", "check_output_file", "NullSink", "PngSink", "VideoSink", "ShmSink", "SHM_SINK_HEADER"]

SHM_SINK_HEADER = struct.Struct("<4sIIQq36x")  # 64 bytes


SHM_NAME = re.compile(r"[A-Za-z0-9._-]{1,200}")


def _folder_problem(folder: Path) -> str | None:
    """Why files cannot be created in ``folder`` (None when they can)."""
    if not folder.exists():
        return f"the folder {str(folder)!r} does not exist"
    if not folder.is_dir():
        return f"{str(folder)!r} is not a folder"
    if not os.access(folder, os.W_OK | os.X_OK):
        return f"the folder {str(folder)!r} is not writable"
    return None


def check_output_file(path: str | os.PathLike[str]) -> str | None:
    """Why ``path`` cannot be written as a file (atomically: a temporary name in its folder, then
    renamed), or None. Creates nothing."""
    p = Path(path)
    if p.is_dir():
        return "is a directory, not a file"
    if p.exists() and not p.is_file():
        return "exists and is not a regular file"
    return _folder_problem(p.resolve().parent)


def check_sink(spec: str) -> None:
    """Raise WarpError (``--sink SPEC: what``) when ``spec`` names a sink that could not be
    written: an unknown kind, a video file in a missing or read-only folder, a PNG folder that is
    a file, a bad shared-memory name. Creates nothing."""
    kind, sep, arg = spec.partition(":")
    where = f"--sink {spec}"
    if spec == "null":
        return
    if not (sep and arg and kind in ("png", "video", "shm")):
        raise WarpError(where, "must be null, png:DIR, video:FILE.mp4 or shm:NAME")
    if kind == "video":
        if not arg.endswith(".mp4"):
            raise WarpError(where, "the file name must end in .mp4")
        for path in (Path(arg), Path(arg + ".partial")):
            if (problem := check_output_file(path)):
                raise WarpError(where, problem)
    elif kind == "png":
        folder = Path(arg)
        if folder.exists():
            if (problem := _folder_problem(folder)):
                raise WarpError(where, problem)
        else:
            # created with its parents: the nearest folder that exists must be writable
            up = folder.resolve().parent
            while not up.exists():
                up = up.parent
            if (problem := _folder_problem(up)):
                raise WarpError(where, problem)
    else:
        if not SHM_NAME.fullmatch(arg) or arg.startswith("."):
            raise WarpError(where, "the name must be letters, digits, '.', '_' or '-'")
        if (problem := _folder_problem(Path("/dev/shm"))):
            raise WarpError(where, problem)


class NullSink:
    needs_pixels = False

    def write(self, refresh: int, vsync_ns: int, image: np.ndarray | None) -> None:
        pass

    def close(self) -> None:
        pass


class PngSink:
    needs_pixels = True

    def __init__(self, folder: str) -> None:
        self.folder = Path(folder)
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise WarpError(f"--sink png:{folder}", err.strerror or str(err)) from None
        if not self.folder.is_dir():
            raise WarpError(f"--sink png:{folder}", "is not a directory")

    def write(self, refresh: int, vsync_ns: int, image: np.ndarray | None) -> None:
        from warp.image_io import write_png

        write_png(str(self.folder / f"refresh-{refresh:06d}.png"), image)

    def close(self) -> None:
        pass


class VideoSink:
    needs_pixels = True

    def __init__(self, path: str, refresh_hz: Fraction) -> None:
        import av  # PyAV: the daemon's video of what the user saw

        if not path.endswith(".mp4"):
            raise WarpError(f"--sink video:{path}", "the file name must end in .mp4")
        self.path = Path(path)
        self.partial = self.path.with_name(self.path.name + ".partial")
        try:
            self._out = av.open(str(self.partial), mode="w", format="mp4")
        except (OSError, av.error.FFmpegError) as err:
            raise WarpError(f"--sink video:{path}", str(err)) from None
        rate = Fraction(refresh_hz).limit_denominator(1000)
        codec = "libx264" if "libx264" in av.codecs_available else "mpeg4"
        self._stream = self._out.add_stream(codec, rate=rate)
        self._stream.pix_fmt = "yuv420p"
        self._av = av
        self._sized = False

    def write(self, refresh: int, vsync_ns: int, image: np.ndarray | None) -> None:
        h, w = image.shape[:2]
        if not self._sized:
            self._stream.width, self._stream.height = w - w % 2, h - h % 2
            self._sized = True
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(image[: h - h % 2, : w - w % 2, :3]), format="rgb24")
        try:
            for packet in self._stream.encode(frame):
                self._out.mux(packet)
        except (OSError, self._av.error.FFmpegError) as err:
            raise WarpError(f"--sink video:{self.path}", str(err)) from None

    def close(self) -> None:
        if self._out is None:
            return
        try:
            if self._sized:
                for packet in self._stream.encode():
                    self._out.mux(packet)
            self._out.close()
            if self._sized:
                os.replace(self.partial, self.path)
            else:
                self.partial.unlink(missing_ok=True)
        except (OSError, self._av.error.FFmpegError) as err:
            raise WarpError(f"--sink video:{self.path}", str(err)) from None
        finally:
            self._out = None


class ShmSink:
    needs_pixels = True

    def __init__(self, name: str, width: int, height: int) -> None:
        if not SHM_NAME.fullmatch(name) or name.startswith("."):
            raise WarpError(f"--sink shm:{name}", "the name must be letters, digits, '.', '_' or '-'")
        self.path = Path("/dev/shm") / name
        self.width, self.height = width, height
        size = SHM_SINK_HEADER.size + width * height * 4
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
        except OSError as err:
            raise WarpError(f"--sink shm:{name}", err.strerror or str(err)) from None
        try:
            os.ftruncate(fd, size)
            self._map = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        self._map[: SHM_SINK_HEADER.size] = SHM_SINK_HEADER.pack(b"M2PS", width, height, 0, -1)
        self._seq = 0

    def write(self, refresh: int, vsync_ns: int, image: np.ndarray | None) -> None:
        self._map[SHM_SINK_HEADER.size:] = np.ascontiguousarray(image).tobytes()
        self._seq += 1
        self._map[: SHM_SINK_HEADER.size] = SHM_SINK_HEADER.pack(b"M2PS", self.width, self.height, self._seq, vsync_ns)

    def close(self) -> None:
        if self._map is not None:
            self._map.close()
            self._map = None
            self.path.unlink(missing_ok=True)


def open_sink(spec: str, width: int, height: int, refresh_hz: Fraction):
    """The sink ``spec`` names (see the module docstring); ``width`` x ``height`` is the image
    (both eyes side by side)."""
    check_sink(spec)
    kind, _, arg = spec.partition(":")
    if spec == "null":
        return NullSink()
    if kind == "png":
        return PngSink(arg)
    if kind == "video":
        return VideoSink(arg, refresh_hz)
    return ShmSink(arg, width, height)
