"""``measure-rig --plot`` and ``measure-video --plot``: both signals of a measurement in the motion's
unit, the display drawn as measured and shifted back by the cross-correlation lag (aligned), each
movement onset marked on both; PNG through matplotlib's Agg backend, written atomically."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from latency.errors import LatencyError
from latency.plot import save_png
from latency.onsets import Alignment

__all__ = ["write_measure_plot"]

MAX_POINTS = 20_000
"""Points drawn per line at most (an hour's recording is decimated to this)."""


def write_measure_plot(a: Alignment, path: str, title: str, unit: str) -> None:
    """Write the aligned signals of ``a`` to ``path`` (``unit``: the motion's, e.g. "deg", "px")."""
    if not path.lower().endswith(".png"):
        raise LatencyError("--plot", f"must end in .png, got {path!r}")
    step = max(1, a.t_ns.size // MAX_POINTS)
    t = (a.t_ns[::step] - a.t_ns[0]) * 1e-9
    t0 = a.t_ns[0]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(12, 6.5), sharex=True)
    top.plot(t, a.motion[::step], color="tab:blue", lw=1, label="motion")
    top.plot(t, a.display_cal[::step], color="tab:orange", lw=1, label="display (calibrated)")
    top.set_ylabel(f"position ({unit})")
    top.set_title(f"{title}\nas recorded: {a.events} onsets, threshold {a.threshold:.3g} {unit} on both signals",
                  fontsize=10)
    bottom.plot(t, a.motion[::step], color="tab:blue", lw=1, label="motion")
    bottom.plot(t - a.xcorr_lag_ns * 1e-9, a.display_cal[::step], color="tab:orange", lw=1, ls="--",
                label=f"display, {a.xcorr_lag_ns / 1e6:.2f} ms earlier (cross-correlation lag)")
    bottom.set_ylabel(f"position ({unit})")
    bottom.set_xlabel("time since the first sample (s)")
    bottom.set_title("aligned by the lag over the whole recording", fontsize=10)
    for ax in (top, bottom):
        ax.vlines((a.motion_onsets_ns - t0) * 1e-9, 0, 1, transform=ax.get_xaxis_transform(), color="tab:blue",
                  lw=0.7, alpha=0.6, label="motion onset")
    top.vlines((a.display_onsets_ns - t0) * 1e-9, 0, 1, transform=top.get_xaxis_transform(), color="tab:red",
               lw=0.7, alpha=0.6, label="display onset")
    for ax in (top, bottom):
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    save_png(fig, path)
