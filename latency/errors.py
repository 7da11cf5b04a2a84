"""The error base of latency/."""

from devices.errors import M2PError

__all__ = ["LatencyError", "LatencyConfigError"]


class LatencyError(M2PError):
    """Base of every error raised by latency/ (config, model, report)."""


class LatencyConfigError(LatencyError):
    """A bad pipeline or headset config value; ``where`` is ``FILE: key.path`` (or ``--set: key.path``)."""
