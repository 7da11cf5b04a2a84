"""Helpers for the latency tests: run a pipeline to its budget, run the command line."""

from __future__ import annotations

import pytest

from latency.config import load_pipeline
from latency.metrics import Budget, measure
from latency.pipeline import simulate


def _run_budget(name: str, **kw) -> Budget:
    cfg = load_pipeline(name, **kw)
    return measure(cfg, simulate(cfg))


@pytest.fixture(scope="session")
def run_budget():
    """Load, simulate and measure a pipeline: ``run_budget(name, **load_pipeline_kwargs)``."""
    return _run_budget
