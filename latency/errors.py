"""The error base of latency/."""

from devices.errors import M2PError

__all__ = ["LatencyError", "LatencyConfigError", "printable"]


def printable(text: str) -> str:
    """``text`` with control characters (ESC, newlines...) written as ``\\x1b``: an argument echoed
    in an error line must not drive the terminal or break the line in two."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class LatencyError(M2PError):
    """Base of every error raised by latency/ (config, model, report)."""

    def __init__(self, where: str | None, what: str) -> None:
        super().__init__(None if where is None else printable(where), printable(what))
        # simpy re-raises a failed process's exception as ``type(err)(*err.args)``: keep both parts
        self.args = (self.where, self.what)

    def __str__(self) -> str:
        return self.line()


class LatencyConfigError(LatencyError):
    """A bad pipeline or headset config value; ``where`` is ``FILE: key.path`` (or ``--set: key.path``)."""
