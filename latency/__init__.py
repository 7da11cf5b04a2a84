"""latency/: the motion-to-photon pipeline modelled in simulated time (simpy, integer ns)."""

from latency.errors import LatencyError

__all__ = ["LatencyError"]
