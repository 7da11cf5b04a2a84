"""The project's one error base, and the one way a command line reports it.

Every package derives its own base from :class:`M2PError` (``DeviceError`` here,
``warp.errors.WarpError``, ``latency.errors.LatencyError``). An error carries *where*
(a file and key, a file and line, a peer and field) and *what* went wrong; command lines
print it as one line, ``error: <where>: <what>``, and exit with status 2.
"""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Callable, Sequence

__all__ = ["M2PError", "DeviceError", "CommandLineParser", "run_command", "printable", "EXIT_USAGE"]

EXIT_USAGE = 2


def printable(text: str) -> str:
    """``text`` with control characters (ESC, newlines...) written as ``\\x1b``: an argument echoed
    in an error line must not drive the terminal or break the line in two."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class M2PError(Exception):
    """An error a user can act on: ``where`` names the place, ``what`` says what is wrong.

    Both are kept printable (control characters escaped), and both are the exception's
    ``args``, so code that rebuilds an exception as ``type(err)(*err.args)`` (simpy does, when
    a process fails) gets the same error back.
    """

    def __init__(self, where: str | None, what: str) -> None:
        self.where = None if where is None else printable(str(where))
        self.what = printable(str(what))
        super().__init__(self.where, self.what)

    def __str__(self) -> str:
        return self.line()

    def line(self) -> str:
        return f"{self.where}: {self.what}" if self.where else self.what


class DeviceError(M2PError):
    """Base of every error raised by devices/ (drivers, traces, fusion, prediction)."""


class CommandLineParser(argparse.ArgumentParser):
    """``argparse`` in the project's error style: a usage error is one line naming the command
    (``error: vr-trace info: the following arguments are required: trace``), exit status 2.
    Subparsers made from it are of the same class."""

    def error(self, message: str):  # type: ignore[override]
        raise M2PError(self.prog, message)


def run_command(main: Callable[[Sequence[str] | None], int | None], argv: Sequence[str] | None = None) -> int:
    """Run a command-line ``main`` and turn project errors into one line on stderr.

    ``--debug`` anywhere in argv shows the traceback as well. Ctrl-C exits 130 quietly.
    Returns the exit status; the console-script wrappers pass it to ``sys.exit``.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    try:
        return int(main(args) or 0)
    except M2PError as err:
        if debug:
            traceback.print_exc()
        print(f"error: {err.line()}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
