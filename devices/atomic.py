"""Writing a file so that nothing is half-written: the one way every m2p command writes output.

The content goes to a temporary file beside the destination, is flushed to disk, and is renamed
over the destination only when complete; on any error the temporary file is removed and the
destination is left as it was. The result gets ordinary permissions (0666 less the umask), not
the private ones of a temporary file.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from devices.errors import DeviceError, M2PError

__all__ = ["OutputError", "atomic_write"]


class OutputError(DeviceError):
    """An output file could not be written; ``where`` is its path."""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[Any]], object], *, binary: bool = False,
                 error: type[M2PError] = OutputError) -> None:
    """Call ``write(file)`` on a temporary file beside ``path``, then rename it over ``path``.

    Text files are opened with ``newline=""`` (the writer chooses line ends). An ``OSError``
    becomes an :class:`OutputError` naming ``path``; other exceptions pass through unchanged.
    """
    p = Path(path)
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
        os.replace(tmp, p)
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError):
            raise error(str(p), f"cannot write ({err.strerror or err})") from None
        raise
