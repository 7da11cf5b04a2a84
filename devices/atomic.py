"""Writing a file so that nothing is half-written: how m2p's commands write a finished output
(outputs streamed while they grow, ``vr-trace record``'s trace and the MP4 sinks, go to a
``.partial`` file beside the destination and are renamed the same way when complete).

The content goes to a temporary file beside the destination, is flushed to disk, and is renamed
over the destination only when complete; on any error the temporary file is removed and the
destination is left as it was. The result gets ordinary permissions (0666 less the umask), not
the private ones of a temporary file.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

from devices.errors import DeviceError, M2PError

__all__ = ["OutputError", "Writer", "atomic_write", "atomic_write_many"]


class OutputError(DeviceError):
    """An output file could not be written; ``where`` is its path."""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


Writer = Callable[[IO[Any]], object]
"""Writes a whole file's content to the open file it is given."""


def _write_temporary(p: Path, write: Writer, binary: bool, error: type[M2PError]) -> Path:
    """Write a complete temporary file beside ``p`` (flushed to disk, ordinary permissions)."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    except OSError as err:
        raise error(str(p), f"cannot write here ({err.strerror or err})") from None
    try:
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"newline": ""})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError):
            raise error(str(p), f"cannot write ({err.strerror or err})") from None
        raise
    return Path(tmp)


def atomic_write(path: str | os.PathLike[str], write: Writer, *, binary: bool = False,
                 error: type[M2PError] = OutputError) -> None:
    """Call ``write(file)`` on a temporary file beside ``path``, then rename it over ``path``.

    Text files are opened with ``newline=""`` (the writer chooses line ends). An ``OSError``
    becomes an :class:`OutputError` naming ``path``; other exceptions pass through unchanged.
    """
    atomic_write_many([(path, write, binary)], error=error)


def atomic_write_many(files: Sequence[tuple[str | os.PathLike[str], Writer, bool]], *,
                      error: type[M2PError] = OutputError) -> None:
    """Write several files as one: all or none of them appear.

    ``files`` holds ``(path, write, binary)`` triples as for :func:`atomic_write`. Every
    temporary is written completely first; only then are they renamed into place, in order.
    On any failure every temporary is removed and the destinations keep their old content; a
    rename that fails after others succeeded (rare: each temporary lies in its destination's
    folder, and a destination that is a folder is refused before any rename) removes the files
    already renamed into place, so none of the new files is left. Two entries naming the same
    path are an error.
    """
    paths = [Path(path) for path, _, _ in files]
    for i, p in enumerate(paths):
        if any(os.path.abspath(p) == os.path.abspath(q) for q in paths[:i]):
            raise error(str(p), "named twice among the outputs")
    temps: list[Path] = []
    placed: list[Path] = []
    try:
        for p, (_, write, binary) in zip(paths, files):
            temps.append(_write_temporary(p, write, binary, error))
        for p in paths:
            if p.is_dir():
                raise error(str(p), "cannot write: is a directory")
        for p, tmp in zip(paths, temps):
            try:
                os.replace(tmp, p)
            except OSError as err:
                raise error(str(p), f"cannot write ({err.strerror or err})") from None
            placed.append(p)
    except BaseException:
        for tmp in temps:
            tmp.unlink(missing_ok=True)
        for p in placed:
            p.unlink(missing_ok=True)
        raise
