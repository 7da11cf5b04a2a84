"""Streaming quantiles of non-negative floats that span decades (the closed loop's registration
error, degrees), in memory bounded by bins, not samples: :class:`latency.metrics.Series` (the
one streaming estimator, and its one quantile definition) counting logarithmic bins.

Each value is counted in a bin 0.23 % wide (1000 per decade) between ``lo`` and ``hi`` (values
below ``lo`` share bin 0, from 0); a quantile is numpy's default, linear between the order
statistics around (n - 1) q (:meth:`latency.metrics.Series.order_bins`), each order statistic
taken as its bin's geometric centre (bin 0: 0), so it is within 0.12 % of numpy's (or within
``lo`` of it), never above the maximum. Count, mean and maximum are exact. Integer ns figures
(latencies) use :class:`~latency.metrics.Series` directly: exact there.
"""

from __future__ import annotations

import math

import numpy as np

from latency.metrics import Series

__all__ = ["Quantiles"]


class Quantiles:
    """Accumulates values with :meth:`add`; :meth:`summary` gives p50, p95, p99, max, mean."""

    def __init__(self, lo: float = 1e-7, hi: float = 1e6, per_decade: int = 1000) -> None:
        if not 0 < lo < hi:
            raise ValueError(f"need 0 < lo < hi, got {lo}, {hi}")
        self.lo, self.per_decade = float(lo), int(per_decade)
        self._bins = int(math.ceil(math.log10(hi / lo) * per_decade))
        self._keys = Series()                   # of bin indices: 0 = [0, lo), j >= 1 = [edge j-1, edge j)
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
        np.clip(j, 0, self._bins, out=j)
        self._keys.add(j)
        self.n += x.size
        self.total += float(x.sum())
        self.max = max(self.max, float(x.max()))

    @property
    def counts(self) -> np.ndarray:
        """(bins + 1,) int64 count of each bin of :meth:`edges` (bin 0: [0, lo))."""
        out = np.zeros(self._bins + 1, dtype=np.int64)
        k = self._keys
        if k.counts is not None:            # the keys span < MAX_BINS: shift 0, one count per bin
            out[k.base:k.base + k.counts.size] = k.counts
        return out

    def _value(self, j: int) -> float:
        """The value bin ``j`` stands for: its geometric centre (bin 0: 0)."""
        return 0.0 if j <= 0 else self.lo * 10.0 ** ((j - 0.5) / self.per_decade)

    def quantile(self, p: float) -> float:
        """The p-quantile (0 <= p <= 1); nan when empty."""
        if self.n == 0:
            return float("nan")
        a, b, f = self._keys.order_bins(100.0 * p)
        va, vb = self._value(a), self._value(b)
        return min(va + f * (vb - va), self.max)

    @property
    def mean(self) -> float:
        return self.total / self.n if self.n else float("nan")

    def summary(self, scale: float = 1.0, digits: int = 4) -> dict[str, float]:
        """{"p50", "p95", "p99", "max", "mean"}, each times ``scale``, rounded to ``digits``."""
        out = {f"p{q}": self.quantile(q / 100) for q in (50, 95, 99)}
        out["max"], out["mean"] = self.max, self.mean
        return {k: round(v * scale, digits) for k, v in out.items()}
