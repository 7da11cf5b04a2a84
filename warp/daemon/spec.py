"""The ``kind:key=value,...`` specs of ``warpd serve --tracker`` (synthetic, moves): one parser."""

from __future__ import annotations

import math

from warp.errors import WarpError

__all__ = ["parse_spec_values"]

def parse_spec_values(spec: str, keys: dict[str, tuple[float, float]]) -> dict[str, float]:
    """The ``key=value,...`` after ``kind:`` in a ``--tracker`` spec, each checked against its
    ``keys[key]`` = (lowest, highest); a WarpError naming the spec and the key."""
    values: dict[str, float] = {}
    for part in filter(None, (p.strip() for p in spec.partition(":")[2].split(","))):
        key, sep, raw = part.partition("=")
        if not sep or key not in keys:
            raise WarpError(f"--tracker {spec}", f"expected key=value with keys {', '.join(keys)}, got {part!r}")
        try:
            v = float(raw)
        except ValueError:
            raise WarpError(f"--tracker {spec}", f"{key} must be a number, got {raw!r}") from None
        lo, hi = keys[key]
        if not (math.isfinite(v) and lo <= v <= hi):
            raise WarpError(f"--tracker {spec}", f"{key} must be in [{lo:g}, {hi:g}], got {raw}")
        values[key] = v
    return values

