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
from latency.report import scan_edges  # noqa: E402

__all__ = ["write_plot"]

_COLOURS = {"I": "tab:purple", "S": "tab:blue", "R": "tab:green", "G": "tab:orange", "W": "tab:red", "V": "tab:gray"}


_LETTERS = {"I": "input", "S": "simulation", "R": "render", "G": "GPU", "W": "warp", "V": "scanout (first to last line showing it)"}


def save_png(fig, path: str, dpi: int = 90) -> None:
    """Write matplotlib figure ``fig`` to ``path`` as a PNG (atomically: a failure leaves no
    partial file; LatencyError names the path), then close it: every plot of vr-latency."""
    try:
        atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=dpi), binary=True, error=LatencyError)
    finally:
        plt.close(fig)


def write_plot(budgets: list, path: str, gantt_frames: int = 3) -> None:
    """Write the figure for each budget (a :class:`Figures`, or a :class:`Budget`), one row of two
    panels per pipeline: the view latency per group of sampled lines, and a Gantt chart of the
    first frames shown, to ``path``."""
    figs = [b.figures() if isinstance(b, Budget) else b for b in budgets]
    rows = len(figs)
    fig, axes = plt.subplots(rows, 2, figsize=(13, 3.4 * rows), squeeze=False)
    for (ax_d, ax_g), f in zip(axes, figs):
        first, last = scan_edges(f.cfg)
        # Figures.bands are in image order: drawn along the scan, group 1 the first scanned
        along = f.bands[::-1] if f.cfg.scanout.direction in ("bottom-to-top", "right-to-left") else f.bands
        ax_d.bxp(along, showfliers=False)
        ax_d.set_xticks(range(1, len(along) + 1), [str(i + 1) for i in range(len(along))])
        ax_d.set_xlabel(f"group of sampled lines along the scan (1 = first, at the {first} edge; {len(along)} = last, "
                        f"at the {last})", fontsize=8)
        ax_d.set_ylabel("view latency (ms)")
        ax_d.set_title(f"{f.cfg.name}: view latency per group of lines, {f.refreshes} refreshes\n"
                       "(box: quartiles and median, whiskers p1–p99)", fontsize=9)
        if f.head is not None:
            _gantt(ax_g, f.head, gantt_frames)
    fig.tight_layout()
    save_png(fig, path)


def _gantt(ax, b: Budget, count: int) -> None:
    from matplotlib.patches import Patch

    log = b.log
    first = int(b.frame[0, 0])
    ids = range(first, min(first + count, len(log.frames)))
    lanes = ["CPU1", "CPU2", "GPU", "WARP", "VID"]
    t0 = min(log.frames[i].cpu_start for i in ids)
    for i in ids:
        f = log.frames[i]
        shade = 0.5 + 0.5 * ((i - first) % 2)
        for _s, lane, letter, a_name, e_name in FRAME_STAGES:
            a, e = getattr(f, a_name), getattr(f, e_name)
            if a < 0 or e <= a:
                continue
            row = {"cpu1": 0, "render": 1 if b.cfg.cpu.threads == 2 else 0, "gpu": 2}[lane]
            ax.broken_barh([((a - t0) / 1e6, (e - a) / 1e6)], (row - 0.4, 0.8), color=_COLOURS[letter], alpha=shade)
        hit = np.argwhere(b.frame == i)
        if hit.size:
            n = int(hit[0, 0])
            lo, hi = (b.photon[n][b.frame[n] == i].min() - t0) / 1e6, (b.photon[n][b.frame[n] == i].max() - t0) / 1e6
            ax.broken_barh([(lo, max(hi - lo, 0.2))], (3.6, 0.8), color=_COLOURS["V"], alpha=shade)
    for w in log.warps:
        if w.frame in ids and w.start >= t0:
            ax.broken_barh([((w.start - t0) / 1e6, (w.end - w.start) / 1e6)], (2.6, 0.8), color=_COLOURS["W"])
    period = b.cfg.display.period_ns / 1e6
    right = ax.get_xlim()[1]
    for x in np.arange(0, right, period):
        ax.axvline(x, color="k", lw=0.5, ls=":")
    ax.set_yticks(range(5), lanes)
    ax.set_ylim(4.6, -0.6)
    ax.set_xlabel("ms from the first frame's start (dotted: vsync)")
    ax.set_title(f"{b.cfg.name}: frames {first}–{first + count - 1}\n(alternate frames shaded light and dark)", fontsize=9)
    handles = [Patch(color=c, label=f"{k} {_LETTERS[k]}") for k, c in _COLOURS.items()]
    handles.append(Patch(color="tab:gray", alpha=0.5, label="light / dark: consecutive frames"))
    ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0), frameon=False)


_FIGURES = {"view_latency_ms": "view latency", "action_latency_ms": "action latency", "content_age_ms": "content age",
            "registration_error_deg": "registration error", "registration_error_px": "registration error"}
_WHERE = {"all": "every line", "first": "the first line", "middle": "the middle line", "last": "the last line"}
_UNITS = {"ms": "ms", "deg": "°", "px": "px"}


def figure_words(column: str) -> str:
    """A results column in words with its unit: ``view_latency_ms.all.mean`` -> ``mean view
    latency of every line (ms)``; other columns as they are."""
    parts = column.split(".")
    if len(parts) == 3 and parts[0] in _FIGURES and parts[1] in _WHERE:
        unit = _UNITS[parts[0].rsplit("_", 1)[1]]
        return f"{parts[2]} {_FIGURES[parts[0]]} of {_WHERE[parts[1]]} ({unit})"
    return column


def key_words(key: str) -> str:
    """A config key in words with its unit, from its documentation (``display.refresh_hz`` ->
    ``refresh rate (Hz)``); ``pipeline`` as it is."""
    from latency.schema import SCHEMA

    k = SCHEMA.get(key)
    if k is None:
        return key
    doc = k.doc
    for stop in (";", ". ", ", ", " (", ": every"):        # the first clause: a name, not the explanation
        doc = doc.split(stop)[0]
    doc = doc.rstrip(".")
    if len(doc) > 2 and doc[1] == ":" and doc[0].isupper():        # "G: GPU drawing time": the lane letter
        doc = doc[2:].strip()
    doc = doc[0].lower() + doc[1:] if doc[:2].isupper() is False else doc
    unit = "" if k.unit in ("", "-") else f" ({k.unit})"
    return f"{doc}{unit}"


def write_sweep_plot(rows: list[dict], keys, path: str, figure: str = "view_latency_ms.all.mean") -> None:
    """One panel per swept key: ``figure`` (ms) against the key's value, one line per pipeline (and
    headset), averaged over the other keys' values; titles and axes in words with units (from
    the keys' documentation); written atomically to ``path``."""
    keys = list(keys) or ["pipeline"]
    fig, axes = plt.subplots(1, len(keys), figsize=(5.5 * len(keys), 4.2), squeeze=False)
    what = figure_words(figure)
    for ax, key in zip(axes[0], keys):
        lines: dict[str, dict] = {}
        for r in rows:
            label = r["pipeline"] + (f" on {r['headset']}" if r["headset"] and r["headset"] != "own" else "")
            lines.setdefault(label, {}).setdefault(r.get(key), []).append(r[figure])
        xs_all = sorted({r.get(key) for r in rows}, key=lambda v: (isinstance(v, str), v))
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in xs_all)
        for label, by_x in lines.items():
            xs = [x for x in xs_all if x in by_x]
            ys = [float(np.mean(by_x[x])) for x in xs]
            ax.plot(xs if numeric else [xs_all.index(x) for x in xs], ys, marker="o", label=label)
        if not numeric:
            ax.set_xticks(range(len(xs_all)), [str(x) for x in xs_all], rotation=30, ha="right")
        ax.set_xlabel(f"{key_words(key)}\n[{key}]", fontsize=9)
        ax.set_ylabel(what)
        others = [key_words(k).split(" (")[0] for k in keys if k != key]
        head = what.split(" (")[0]
        ax.set_title(f"{head[0].upper() + head[1:]} against {key_words(key).split(' (')[0]}"
                     + (f"\n(mean over {', '.join(others)})" if others else ""), fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_png(fig, path)
