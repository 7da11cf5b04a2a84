"""``--plot``: a PNG with the view latency distribution per band of scanlines and a Gantt chart of
a few frames, drawn with matplotlib's Agg backend (no display needed), written atomically."""

from __future__ import annotations


import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from devices.atomic import atomic_write  # noqa: E402
from latency.errors import LatencyError  # noqa: E402
from latency.metrics import Budget  # noqa: E402
from latency.records import FRAME_STAGES  # noqa: E402

__all__ = ["write_plot"]

_COLOURS = {"I": "tab:purple", "S": "tab:blue", "R": "tab:green", "G": "tab:orange", "W": "tab:red", "V": "tab:gray"}


def write_plot(budgets: list[Budget], path: str, bands: int = 8, gantt_frames: int = 3) -> None:
    """Write the figure for each budget (one row of two panels per pipeline) to ``path``."""
    rows = len(budgets)
    fig, axes = plt.subplots(rows, 2, figsize=(13, 3.2 * rows), squeeze=False)
    for (ax_d, ax_g), b in zip(axes, budgets):
        k = b.view.shape[1]
        groups = np.array_split(np.arange(k), min(bands, k))
        data = [b.view[:, g].ravel() / 1e6 for g in groups]
        ax_d.boxplot(data, whis=(1, 99), showfliers=False)
        ax_d.set_xticks(range(1, len(groups) + 1), [f"{i + 1}" for i in range(len(groups))])
        ax_d.set_xlabel("band of scanlines (1 = top / left)")
        ax_d.set_ylabel("view latency (ms)")
        ax_d.set_title(f"{b.cfg.name}: view latency per band (whiskers p1–p99)", fontsize=9)
        _gantt(ax_g, b, gantt_frames)
    fig.tight_layout()
    try:
        atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=90), binary=True, error=LatencyError)
    finally:
        plt.close(fig)


def _gantt(ax, b: Budget, count: int) -> None:
    log = b.log
    first = int(b.frame[0, 0])
    ids = range(first, min(first + count, len(log.frames)))
    lanes = ["CPU1", "CPU2", "GPU", "WARP", "VID"]
    t0 = min(log.frames[i].cpu_start for i in ids)
    for i in ids:
        f = log.frames[i]
        for _s, lane, letter, a_name, e_name in FRAME_STAGES:
            a, e = getattr(f, a_name), getattr(f, e_name)
            if a < 0 or e <= a:
                continue
            row = {"cpu1": 0, "render": 1 if b.cfg.cpu.threads == 2 else 0, "gpu": 2}[lane]
            ax.broken_barh([((a - t0) / 1e6, (e - a) / 1e6)], (row - 0.4, 0.8), color=_COLOURS[letter], alpha=0.5 + 0.5 * ((i - first) % 2))
        hit = np.argwhere(b.frame == i)
        if hit.size:
            n = int(hit[0, 0])
            lo, hi = (b.photon[n][b.frame[n] == i].min() - t0) / 1e6, (b.photon[n][b.frame[n] == i].max() - t0) / 1e6
            ax.broken_barh([(lo, max(hi - lo, 0.2))], (3.6, 0.8), color=_COLOURS["V"], alpha=0.5 + 0.5 * ((i - first) % 2))
    for w in log.warps:
        if w.frame in ids and w.start >= t0:
            ax.broken_barh([((w.start - t0) / 1e6, (w.end - w.start) / 1e6)], (2.6, 0.8), color=_COLOURS["W"])
    period = b.cfg.display.period_ns / 1e6
    right = ax.get_xlim()[1]
    for x in np.arange(0, right, period):
        ax.axvline(x, color="k", lw=0.5, ls=":")
    ax.set_yticks(range(5), lanes)
    ax.set_ylim(4.6, -0.6)
    ax.set_xlabel("ms (dotted: vsync)")
    ax.set_title(f"{b.cfg.name}: frames {first}–{first + count - 1}", fontsize=9)


def write_sweep_plot(rows: list[dict], keys, path: str, figure: str = "view_latency_ms.all.mean") -> None:
    """One panel per swept key: ``figure`` (ms) against the key's value, one line per pipeline (and
    headset), averaged over the other keys' values; written atomically to ``path``."""
    keys = list(keys) or ["pipeline"]
    fig, axes = plt.subplots(1, len(keys), figsize=(5.5 * len(keys), 4), squeeze=False)
    for ax, key in zip(axes[0], keys):
        lines: dict[str, dict] = {}
        for r in rows:
            label = r["pipeline"] + (f" on {r['headset']}" if r["headset"] else "")
            lines.setdefault(label, {}).setdefault(r.get(key), []).append(r[figure])
        xs_all = sorted({r.get(key) for r in rows}, key=lambda v: (isinstance(v, str), v))
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in xs_all)
        for label, by_x in lines.items():
            xs = [x for x in xs_all if x in by_x]
            ys = [float(np.mean(by_x[x])) for x in xs]
            ax.plot(xs if numeric else [xs_all.index(x) for x in xs], ys, marker="o", label=label)
        if not numeric:
            ax.set_xticks(range(len(xs_all)), [str(x) for x in xs_all], rotation=30, ha="right")
        ax.set_xlabel(key)
        ax.set_ylabel(f"{figure} (ms)")
        others = [k for k in keys if k != key]
        ax.set_title(f"{figure} against {key}" + (f"\n(mean over {', '.join(others)})" if others else ""), fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    try:
        atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=90), binary=True, error=LatencyError)
    finally:
        plt.close(fig)
