"""The error base of latency/."""

from devices.errors import M2PError

__all__ = ["LatencyError"]


class LatencyError(M2PError):
    """Base of every error raised by latency/ (config, model, report)."""
