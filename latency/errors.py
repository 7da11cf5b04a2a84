"""The error base of latency/."""

from devices.errors import M2PError

__all__ = ["LatencyError", "LatencyConfigError"]


class LatencyError(M2PError):
    """Base of every error raised by latency/ (config, model, report)."""

    def __init__(self, where: str | None, what: str) -> None:
        super().__init__(where, what)
        # simpy re-raises a failed process's exception as ``type(err)(*err.args)``: keep both parts
        self.args = (where, what)

    def __str__(self) -> str:
        return self.line()


class LatencyConfigError(LatencyError):
    """A bad pipeline or headset config value; ``where`` is ``FILE: key.path`` (or ``--set: key.path``)."""
