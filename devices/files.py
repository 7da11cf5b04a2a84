"""Whether a path can be read as an input file: the check a command makes before reading one.

Checked by ``stat`` alone, never by opening, so a FIFO cannot block the command and a folder or
a device is named as what it is instead of "no such file".
"""

from __future__ import annotations

import os
import stat

__all__ = ["file_problem"]


def file_problem(path: str | os.PathLike[str], noun: str = "file") -> str | None:
    """Why ``path`` cannot be read as a ``noun`` ("trace file", "config file" ...), or None."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return "no such file"
    except OSError as err:
        return f"cannot read ({err.strerror or err})"
    if stat.S_ISDIR(mode):
        return f"is a directory, not a {noun}"
    if stat.S_ISREG(mode):
        return None
    kind = ("a FIFO" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
            else "a socket" if stat.S_ISSOCK(mode) else "special")
    return f"not a regular file ({kind})"
