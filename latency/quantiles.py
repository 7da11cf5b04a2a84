"""Streaming summary statistics of non-negative values, in memory bounded by bins, not samples.

Count, mean and maximum are exact; percentiles come from a logarithmic histogram with bins
0.23 % wide (1000 per decade) between ``lo`` and ``hi`` (values below ``lo`` share one bin
from 0), interpolated inside their bin, so a percentile is within 0.25 % of the exact one (or
within ``lo`` of it). The closed loop feeds every scanline of every refresh through one of
these per position, chunk by chunk.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["Quantiles"]


class Quantiles:
    """Accumulates values with :meth:`add`; :meth:`summary` gives p50, p95, p99, max, mean."""

    def __init__(self, lo: float = 1e-7, hi: float = 1e6, per_decade: int = 1000) -> None:
        if not 0 < lo < hi:
            raise ValueError(f"need 0 < lo < hi, got {lo}, {hi}")
        self.lo, self.per_decade = float(lo), int(per_decade)
        self._bins = int(math.ceil(math.log10(hi / lo) * per_decade))
        self.counts = np.zeros(self._bins + 1, dtype=np.int64)   # bin 0: [0, lo)
        self.n = 0
        self.total = 0.0
        self.max = 0.0

    def edges(self) -> np.ndarray:
        """Bin edges (bins + 2,), from 0."""
        return np.concatenate([[0.0], self.lo * 10.0 ** (np.arange(self._bins + 1) / self.per_decade)])

    def add(self, values: np.ndarray) -> None:
        x = np.asarray(values, dtype=np.float64).reshape(-1)
        if x.size == 0:
            return
        if not np.isfinite(x).all() or (x < 0).any():
            raise ValueError("values must be finite and >= 0")
        with np.errstate(divide="ignore"):
            j = np.floor(np.log10(np.maximum(x, self.lo * 0.5) / self.lo) * self.per_decade).astype(np.int64) + 1
        j = np.clip(j, 0, self._bins)
        self.counts += np.bincount(j, minlength=self._bins + 1)
        self.n += x.size
        self.total += float(x.sum())
        self.max = max(self.max, float(x.max()))

    def quantile(self, p: float) -> float:
        """The p-quantile (0 <= p <= 1), interpolated inside its bin; nan when empty."""
        if self.n == 0:
            return float("nan")
        want = p * self.n
        cum = np.cumsum(self.counts)
        j = int(np.searchsorted(cum, want, side="left"))
        j = min(j, self._bins)
        below = float(cum[j - 1]) if j > 0 else 0.0
        frac = min(1.0, max(0.0, (want - below) / max(float(self.counts[j]), 1.0)))
        if j == 0:
            v = self.lo * frac
        else:
            a = self.lo * 10.0 ** ((j - 1) / self.per_decade)
            v = a * 10.0 ** (frac / self.per_decade)
        return min(v, self.max)

    @property
    def mean(self) -> float:
        return self.total / self.n if self.n else float("nan")

    def summary(self, scale: float = 1.0, digits: int = 4) -> dict[str, float]:
        """{"p50", "p95", "p99", "max", "mean"}, each times ``scale``, rounded to ``digits``."""
        out = {f"p{q}": self.quantile(q / 100) for q in (50, 95, 99)}
        out["max"], out["mean"] = self.max, self.mean
        return {k: round(v * scale, digits) for k, v in out.items()}
