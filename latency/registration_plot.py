"""``vr-latency registration --plot``: what the user sees wrong, over time and down the panel.

One PNG (matplotlib, Agg, written atomically): the head's angular speed on top; under it, for
each strategy, a heat map of the registration error by scanline (y, first line at the top) and
time in the trace (x, the same axis as the speed), on one logarithmic colour scale shared by
every strategy, and beside it the error's distribution over every line of every refresh.
The title names the trace, headset, predictor and overrides.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402

from devices.atomic import atomic_write  # noqa: E402
from latency.errors import LatencyError  # noqa: E402
from latency.registration import Result  # noqa: E402

__all__ = ["write_plot"]


def write_plot(results: list[Result], path: str, sets: list[str] | tuple[str, ...] = ()) -> None:
    """Write the figure of ``results`` (one trace, one predictor, several strategies) to ``path``."""
    n = len(results)
    fig = plt.figure(figsize=(14, 1.9 * (n + 1) + 0.8))
    grid = fig.add_gridspec(n + 1, 2, width_ratios=(5, 1.3), hspace=0.6, wspace=0.15)
    r0 = results[0]
    speed_ax = fig.add_subplot(grid[0, 0])
    speed_ax.plot(r0.heat_t_s, r0.speed_deg_s, color="k", lw=0.7)
    speed_ax.set_ylabel("head speed\n(°/s)")
    speed_ax.set_title("head angular speed (mean per time column)", fontsize=9, loc="left")
    speed_ax.set_xlim(r0.heat_t_s[0], r0.heat_t_s[-1] + (r0.heat_t_s[-1] - r0.heat_t_s[0]) / max(len(r0.heat_t_s) - 1, 1))
    hi = max(max(float(r.heat.max()) for r in results), 1e-3)
    norm = LogNorm(vmin=max(hi * 1e-4, 1e-4), vmax=hi)
    edges = r0.distribution.edges()
    image = None
    for i, r in enumerate(results, start=1):
        ax = fig.add_subplot(grid[i, 0], sharex=speed_ax)
        order = np.argsort(r.positions, kind="stable")         # rows in scan order, first on top
        t = r.heat_t_s
        dt = (t[-1] - t[0]) / max(len(t) - 1, 1) if len(t) > 1 else 1.0 / float(r.cfg.display.refresh_hz)
        image = ax.imshow(np.maximum(r.heat[:, order].T, norm.vmin), aspect="auto", origin="upper", norm=norm, cmap="magma",
                          extent=(t[0], t[-1] + dt, r.cfg.scan_lines, 0), interpolation="nearest")
        ax.set_ylabel("scanline\n(scan order)")
        ax.set_title(f"{r.pipeline}: registration error, mean per time column (p99 {r.error_deg['all']['p99']:.3f}°, "
                     f"{r.error_px['all']['p99']:.1f} px)", fontsize=9, loc="left")
        if i == n:
            ax.set_xlabel("time in the trace (s)")
        else:
            ax.tick_params(labelbottom=False)
        d = fig.add_subplot(grid[i, 1])
        q = r.distribution
        share = q.counts / max(q.n, 1)
        lo = max(q.lo, 1e-4)
        keep = edges[1:] > lo
        d.step(np.maximum(edges[1:][keep], lo), np.cumsum(share)[keep], where="post", color="tab:blue")
        d.set_xscale("log")
        d.set_ylim(0, 1.02)
        d.set_xlim(lo, max(q.max, lo * 10))
        d.set_xlabel("error (°)", fontsize=8)
        d.set_ylabel("share of lines ≤", fontsize=8)
        d.tick_params(labelsize=7)
        d.grid(alpha=0.3)
    if image is not None:
        cax = fig.add_subplot(grid[0, 1])
        pos = cax.get_position()
        cax.set_position((pos.x0, pos.y0 + pos.height * 0.55, pos.width, pos.height * 0.25))
        cbar = fig.colorbar(image, cax=cax, orientation="horizontal")
        cbar.set_label("heat maps: registration error (°)", fontsize=8)
        cbar.ax.tick_params(labelsize=7)
    over = f"; overrides {' '.join(sets)}" if sets else ""
    head = r0.cfg.headset or "each pipeline's own display"
    fig.suptitle(f"Registration error per scanline: trace {r0.trace} ({r0.start_s:.1f}–{r0.end_s:.1f} s), headset {head}, "
                 f"predictor {r0.predictor}{over}", fontsize=11, y=0.995)
    fig.subplots_adjust(top=1.0 - 0.9 / fig.get_figheight(), bottom=0.5 / fig.get_figheight(), left=0.07, right=0.98)
    try:
        atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=80), binary=True, error=LatencyError)
    finally:
        plt.close(fig)
