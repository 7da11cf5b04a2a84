"""latency/: the motion-to-photon pipeline modelled in simulated time (simpy, integer ns).

``load_pipeline`` reads and validates a config (with a headset and overrides), ``simulate`` runs
the model to an event log, ``measure`` turns the log into a :class:`Budget` of per-scanline
view latency, action latency, content age and the stage breakdown. ``registration`` replays a
head trace through a pipeline (the closed loop) and returns the registration error per scanline
as a :class:`Result` (see docs/trace-replay-tests.md).
"""

from latency.config import PipelineConfig, load_pipeline
from latency.errors import LatencyConfigError, LatencyError
from latency.metrics import Budget, measure
from latency.pipeline import Model, simulate
from latency.registration import Result, registration

__all__ = ["LatencyError", "LatencyConfigError", "PipelineConfig", "load_pipeline", "Model", "simulate", "Budget", "measure", "registration", "Result"]
