"""``vr-latency registration --plot``: what the user sees wrong, over time and down the panel.

One PNG (matplotlib, Agg, written atomically): the head's angular speed on top; under it, for
each strategy, a heat map of the registration error by scanline (y, first line along the scan
at the top) and time in the trace (x, the same axis as the speed), on one colour scale shared by
every strategy (square root from zero, zero the palest; ``--vmax`` fixes its top), and beside
it the error's distribution over every line of every refresh; at the bottom one chart comparing
the strategies: the p99 error of each line against its scan position. The title names the
trace (its file name), headset, predictor and overrides.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from latency.plot import save_png  # noqa: E402
from latency.registration import Result  # noqa: E402

__all__ = ["write_plot"]


def line_p99(r: Result) -> tuple[np.ndarray, str]:
    """(K,) p99 of the registration error of each sampled line in scan order (degrees), over
    every refresh when the run kept them (Result.error_deg_lines); for a longer run, the p99 of
    the line's mean per time column, and the label says so."""
    order = np.argsort(r.positions, kind="stable")
    if r.error_deg_lines is not None:
        return np.percentile(r.error_deg_lines[:, order], 99, axis=0), "p99 over every refresh"
    return np.percentile(r.heat[:, order], 99, axis=0), "p99 of the per-time-column means"


def write_plot(results: list[Result], path: str, sets: list[str] | tuple[str, ...] = (), vmax: float | None = None) -> None:
    """Write the figure of ``results`` (one trace, one predictor, several strategies) to ``path``.
    ``vmax``: the top of the heat maps' colour scale (degrees; default the largest mean error of
    any strategy in the run, so every strategy is drawn on the same scale)."""
    from pathlib import Path

    from matplotlib.colors import PowerNorm

    from latency.report import scan_edges

    n = len(results)
    fig = plt.figure(figsize=(14, 1.9 * (n + 1) + 3.6), layout="constrained")
    grid = fig.add_gridspec(n + 2, 2, width_ratios=(5, 1.3), height_ratios=[1.0] * (n + 1) + [1.9])
    r0 = results[0]
    speed_ax = fig.add_subplot(grid[0, 0])
    speed_ax.plot(r0.heat_t_s, r0.speed_deg_s, color="k", lw=0.7)
    speed_ax.set_ylabel("head speed\n(°/s)")
    speed_ax.set_title("head angular speed (mean per time column)", fontsize=9, loc="left")
    speed_ax.set_xlim(r0.heat_t_s[0], r0.heat_t_s[-1] + (r0.heat_t_s[-1] - r0.heat_t_s[0]) / max(len(r0.heat_t_s) - 1, 1))
    hi = float(vmax) if vmax is not None else max(max(float(r.heat.max()) for r in results), 1e-3)
    # square-root scale from zero: small errors stay visible, and zero is the palest colour (not
    # black, which reads as missing data)
    norm = PowerNorm(gamma=0.5, vmin=0.0, vmax=hi)
    cmap = plt.get_cmap("magma_r")
    edges = r0.distribution.edges()
    image = None
    for i, r in enumerate(results, start=1):
        ax = fig.add_subplot(grid[i, 0], sharex=speed_ax)
        order = np.argsort(r.positions, kind="stable")         # rows in scan order, first on top
        t = r.heat_t_s
        dt = (t[-1] - t[0]) / max(len(t) - 1, 1) if len(t) > 1 else 1.0 / float(r.cfg.display.refresh_hz)
        image = ax.imshow(r.heat[:, order].T, aspect="auto", origin="upper", norm=norm, cmap=cmap,
                          extent=(t[0], t[-1] + dt, r.cfg.scan_lines, 0), interpolation="nearest")
        first_edge, last_edge = scan_edges(r.cfg)
        ax.set_ylabel(f"scanline\n(0 = {first_edge})", fontsize=8)
        ax.tick_params(labelsize=7)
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
        cbar = fig.colorbar(image, cax=cax, orientation="horizontal")
        cbar.set_label(f"heat maps: registration error (°), one scale{' (--vmax)' if vmax is not None else ''}",
                       fontsize=8)
        cbar.ax.tick_params(labelsize=7)
    # one chart comparing the strategies: p99 error at each line, first to last along the scan
    cmp_ax = fig.add_subplot(grid[n + 1, :])
    how = ""
    for r in results:
        y, how = line_p99(r)
        x = np.linspace(0.0, 1.0, len(y))
        cmp_ax.plot(x, y, lw=1.2, label=r.pipeline)
    first_edge, last_edge = scan_edges(r0.cfg)
    cmp_ax.set_xlim(0, 1)
    cmp_ax.set_xticks([0, 0.25, 0.5, 0.75, 1.0], [f"first ({first_edge})", "", "middle", "", f"last ({last_edge})"])
    cmp_ax.set_xlabel("scan position (sampled lines, first to last along the scan)")
    cmp_ax.set_ylabel("registration error (°)")
    cmp_ax.set_title(f"The strategies compared: registration error along the scan ({how})", fontsize=9, loc="left")
    cmp_ax.grid(alpha=0.3)
    cmp_ax.legend(fontsize=7, ncol=max(1, min(4, (n + 2) // 3)), loc="upper left")
    over = f"; --set {' '.join(sets)}" if sets else ""
    head = r0.cfg.headset or "each pipeline's own display"
    fig.suptitle(f"Registration error on {Path(r0.trace).name} ({r0.start_s:.1f}–{r0.end_s:.1f} s), {head}, "
                 f"predictor {r0.predictor}{over}", fontsize=11)
    save_png(fig, path, dpi=80)
