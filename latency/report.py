"""Reports of measured budgets: JSON objects, text tables (latency/textable.py), markdown tables,
comparisons, the per-refresh CSV, and the legend saying what each figure is.

Reports read :class:`latency.metrics.Figures` (a :class:`~latency.metrics.Budget` is converted),
so a run of a million refreshes reports like one of sixty. All figures are milliseconds, rounded
to 0.1 us in JSON; the same run gives the same bytes.

Scanlines are named along the scan: the *first*, *middle* and *last* sampled line in scan order
(keys ``first``/``middle``/``last`` in JSON, CSV and Parquet), and tables add the panel edge the
first and last are at (``top``/``bottom`` for vertical scans, ``left``/``right`` for horizontal
ones), which JSON gives as ``scan.first_edge`` / ``scan.last_edge``.
"""

from __future__ import annotations

import csv
import json
from typing import IO, Any

from latency.metrics import POSITIONS, Budget, Figures, scan_picks
from latency.textable import render

__all__ = [
    "budget_json", "dumps", "article_check", "stage_rows", "stage_table", "summary_rows",
    "summary_table", "compare_rows", "compare_table", "compare_json", "markdown", "TOLERANCE_MS",
    "LEGEND", "legend", "scan_order", "scan_edges", "title", "notes", "CSV_FIELDS", "CsvWriter", "sweep_table", "best_rows",
]

TOLERANCE_MS = 0.5

#: What the three figures are, one line each (under every table, and ``--explain``).
LEGEND = (
    ("view latency", "from the sensor sample that set a line's view (head pose) to that line's photons: "
                     "what a head turn feels"),
    ("action latency", "from the input the shown frame's simulation consumed to the line's photons: "
                       "what a button press feels"),
    ("content age", "from the start of the shown frame's simulation step to the line's photons: "
                    "how old the world on screen is"),
)

_EDGES = {"top-to-bottom": ("top", "bottom"), "bottom-to-top": ("bottom", "top"),
          "left-to-right": ("left", "right"), "right-to-left": ("right", "left")}


def _fig(b: Budget | Figures) -> Figures:
    return b.figures() if isinstance(b, Budget) else b


def scan_edges(cfg) -> tuple[str, str]:
    """The panel edges (``top``, ``bottom``, ``left``, ``right``) of the first and last line scanned."""
    return _EDGES[cfg.scanout.direction]


def scan_order(cfg) -> tuple[tuple[str, str, str], tuple[str, str, str]]:
    """The position keys of the first, middle and last sampled line along the scan, and their
    labels with the panel edge (``first (top)``, ``middle``, ``last (bottom)``; ``first (right)``
    ... for a right-to-left scan)."""
    first_edge, last_edge = scan_edges(cfg)
    return ("first", "middle", "last"), (f"first ({first_edge})", "middle", f"last ({last_edge})")


def _direction(cfg) -> str:
    d = cfg.scanout.direction.replace("-", " ")
    return d + (", eyes one after the other" if cfg.scanout.eyes == "sequential" else "")


def _ms(x: float) -> float:
    return round(x / 1e6, 4)


def budget_json(b: Budget | Figures) -> dict[str, Any]:
    """The JSON object of one budget (see docs/latency.md, Figures)."""
    f = _fig(b)
    cfg = f.cfg
    first_edge, last_edge = scan_edges(cfg)
    out: dict[str, Any] = {
        "pipeline": cfg.name,
        "headset": cfg.headset or None,     # null: no headset given
        "frame_ms": round(cfg.display.period_ns / 1e6, 4),
        "frames": f.refreshes,
        "lines": f.lines,
        "scan": {"direction": cfg.scanout.direction, "eyes": cfg.scanout.eyes, "panel_lines": cfg.scan_lines,
                 "first_edge": first_edge, "last_edge": last_edge},
        "seed": cfg.seed,
        "view_latency_ms": f.view,
        "action_latency_ms": f.action,
        "content_age_ms": f.age,
        "frames_dropped": f.frames_dropped,
        "frames_repeated": f.frames_repeated,
        "warps_missed": f.warps_missed,
        "busy_wait_ms": _ms(f.busy_wait_ns),
        "stages": [{"name": n, "mean_ms": s["all"], "p99_ms": s["p99"]} for n, s in f.stages.items()],
    }
    if f.stream is not None:            # a streamed pipeline: ALVR's statistics, beyond them, the counts
        out.update(f.stream)
    a = cfg.article
    if a.diagram:
        out["article"] = {"diagram": a.diagram, "first_ms": a.top_ms, "last_ms": a.bottom_ms,
                          "lowest_ms": a.lowest_ms, "highest_ms": a.highest_ms, "check": article_check(f)}
    return out


def dumps(objs: list[dict[str, Any]]) -> str:
    """One object for one pipeline, a list for several."""
    return json.dumps(objs[0] if len(objs) == 1 else objs, indent=2)


def article_check(b: Budget | Figures) -> str:
    """``"ok"`` when the run reproduces the article's range within ±0.5 ms, ``"off"`` when not,
    ``""`` when the config cites no figure. With a lowest/highest figure (tear lines, bands) the
    lowest scanline latency must match and no scanline may exceed the highest, and the first and
    last line's means must lie in the range; otherwise the first and last means must match (the
    article's panels scan top to bottom: its top is the first line)."""
    f = _fig(b)
    a = f.cfg.article
    if a.top_ms is None or a.bottom_ms is None:
        return ""
    s = f.view
    top, bottom = s["first"]["mean"], s["last"]["mean"]
    tol = TOLERANCE_MS
    if a.lowest_ms is not None and a.highest_ms is not None:
        ok = (abs(s["all"]["min"] - a.lowest_ms) <= tol and s["all"]["max"] <= a.highest_ms + tol
              and all(a.top_ms - tol <= v <= a.bottom_ms + tol for v in (top, bottom)))
    else:
        ok = abs(top - a.top_ms) <= tol and abs(bottom - a.bottom_ms) <= tol
    return "ok" if ok else "off"


def _span(lo: float | None, hi: float | None) -> str:
    return "" if lo is None or hi is None else f"{lo:g}–{hi:g}"


def stage_rows(b: Budget | Figures) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the one-pipeline table: a row per stage, then the three figures; the
    line columns in scan order."""
    f = _fig(b)
    keys, labels = scan_order(f.cfg)
    header = ["stage", "mean ms", "p99 ms", *labels]
    rows = [[name, f"{s['all']:.3f}", f"{s['p99']:.3f}", *[f"{s[k]:.3f}" for k in keys]] for name, s in f.stages.items()]
    for label, t in (("view latency", f.view), ("action latency", f.action), ("content age", f.age)):
        rows.append([label, f"{t['all']['mean']:.3f}", f"{t['all']['p99']:.3f}", *[f"{t[k]['mean']:.3f}" for k in keys]])
    if f.stream is not None:
        rows += alvr_rows(f)
    return header, rows


#: ALVR's statistics as table rows: (label, key in ``alvr`` or ``beyond_alvr``)
_ALVR_ROWS = (("ALVR game", "game_ms"), ("ALVR server comp.", "server_compositor_ms"), ("ALVR encoder", "encoder_ms"),
              ("ALVR network", "network_ms"), ("ALVR decode", "decode_ms"), ("ALVR decoder queue", "decoder_queue_ms"),
              ("ALVR client comp.", "client_compositor_ms"), ("ALVR vsync queue", "vsync_queue_ms"),
              ("ALVR total", "total_pipeline_latency_ms"))
_BEYOND_ROWS = (("+ sensor", "sensor_ms"), ("+ scanout", "scanout_ms"), ("+ display", "display_ms"),
                ("= to the photons", "photon_latency_ms"))


def alvr_rows(f: Figures) -> list[list[str]]:
    """A streamed run's ALVR statistics (mean ms per frame shown) and what ALVR's total leaves
    out up to the photons, as rows of the stage table (the other columns ``-``)."""
    st = f.stream or {}
    a, x = st.get("alvr", {}), st.get("beyond_alvr", {})
    out = [[label, f"{a[k]:.3f}", "-", "-", "-", "-"] for label, k in _ALVR_ROWS]
    out += [[label, f"{x[k]:.3f}", "-", "-", "-", "-"] for label, k in _BEYOND_ROWS]
    return out


def title(b: Budget | Figures, overrides: list[str] | tuple[str, ...] = ()) -> str:
    """``NAME on HEADSET [--set ...]: N refreshes of P ms, scanned DIRECTION, D dropped, R repeated``."""
    f = _fig(b)
    cfg = f.cfg
    head = f" on {cfg.headset}" if cfg.headset else ""
    sets = "".join(f" --set {s}" for s in overrides)
    extra = f"; busy-wait {f.busy_wait_ns / 1e6:.2f} ms/frame" if f.busy_wait_ns else ""
    missed = f", {f.warps_missed} warps missed" if f.warps_missed else ""
    return (f"{cfg.name}{head}{sets}: {f.refreshes} refreshes of {cfg.display.period_ns / 1e6:.2f} ms, scanned "
            f"{_direction(cfg)}, {f.frames_dropped} dropped, {f.frames_repeated} repeated{missed}{extra}")


def legend() -> list[str]:
    return [f"{name}: {what}" for name, what in LEGEND]


def notes(b: Budget | Figures) -> list[str]:
    """What a reader would otherwise misread in these figures (one line each)."""
    f = _fig(b)
    out = []
    if f.stream is not None:
        st = f.stream["stream"]
        out.append(f"streamed: server warp {st['server_warp']}, client warp {st['client_warp']}, {st['slices']} "
                   f"slice(s); {st['frames_lost']} of {st['frames_sent']} frames lost, {st['slices_retransmitted']} "
                   f"slices sent again; {100 * st['stale_share']:.1f}% of refreshes past client.max_warp_ms "
                   f"({st['max_warp_ms']:g} ms: {st['on_stale']}). ALVR rows: mean ms per frame shown, as ALVR's "
                   "statistics define them (network: what is left of its total); + rows: what its total leaves "
                   "out up to the photons a camera sees (docs/streaming.md)")
    head = f.head
    if head is not None and head.frame.size:
        split = (head.frame != head.frame[:, :1]).any(axis=1)
        if split.any():
            keys, labels = scan_order(f.cfg)
            why = ("a frame finishing during scanout is warped into the bands scanned after it, while the "
                   "bands before still show the previous frame" if f.cfg.warp.mode == "continuous" else
                   "a frame finishing during scanout tears in below the line being scanned, the lines above "
                   "still show the previous frame")
            out.append(f"{100 * split.mean():.0f}% of refreshes show two frames: {why}, one frame older, so "
                       f"action latency and content age differ along the scan (here {labels[0]} "
                       f"{f.action[keys[0]]['mean']:.2f}, middle {f.action['middle']['mean']:.2f}, {labels[2]} "
                       f"{f.action[keys[2]]['mean']:.2f} ms of action latency, means over refreshes)."
                       + (" View latency does not jump: each band's view is sampled for that band."
                          if f.cfg.warp.mode == "continuous" else ""))
    return out


def stage_table(b: Budget | Figures, overrides: list[str] | tuple[str, ...] = (), width: int | None = None,
                extra: list[str] | tuple[str, ...] = ()) -> str:
    """The one-pipeline table as text, fitted to ``width`` (None: as wide as it needs);
    ``extra``: more note lines, before the legend (``--camera-fps``'s line)."""
    f = _fig(b)
    header, rows = stage_rows(f)
    rules = (len(f.stages) - 1,) if f.stream is None else (len(f.stages) - 1, len(f.stages) + 2, len(f.stages) + 10)
    return render(title(f, overrides), header, rows, notes=notes(f) + list(extra) + legend(), width=width,
                  rule_after=rules)


def summary_rows(budgets: list[Budget | Figures], check: bool = True) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the side-by-side table: one row per pipeline, with the article's range.
    View and action are the means of the first and last sampled line, in scan order.
    ``check=False`` (a headset or overrides changed the article's assumptions) leaves "match" empty."""
    header = ["pipeline", "article diagram", "article\nms", "view\nfirst–last", "every line\nmin–max", "action\nfirst–last", "match"]
    rows = []
    for b in budgets:
        f = _fig(b)
        a = f.cfg.article
        (first, _m, last), _labels = scan_order(f.cfg)
        v, act = f.view, f.action
        rows.append([
            f.cfg.name, a.diagram, _span(a.top_ms, a.bottom_ms),
            f"{v[first]['mean']:.1f}–{v[last]['mean']:.1f}",
            f"{v['all']['min']:.1f}–{v['all']['max']:.1f}",
            f"{act[first]['mean']:.1f}–{act[last]['mean']:.1f}",
            {"ok": "yes", "off": "NO", "": ""}[article_check(f)] if check else "-",
        ])
    return header, rows


def summary_table(budgets: list[Budget | Figures], title_: str, check: bool = True, width: int | None = 80,
                  extra: list[str] | tuple[str, ...] = ()) -> str:
    """The side-by-side table as text, fitted to ``width`` columns (None: as wide as it needs):
    the article's diagram names are left out first, and the line under the table says so.
    ``extra``: more note lines, before the legend."""
    header, rows = summary_rows(budgets, check)
    figs = [_fig(b) for b in budgets]
    caption = [n for f in figs for n in [f"{f.cfg.name}: {x}" for x in notes(f)]]
    return render(title_, header, rows, notes=caption + list(extra) + legend(), width=width, text_columns=2, optional=(1,),
                  what={1: "the article's diagram names"})


def compare_rows(a: Budget | Figures, b: Budget | Figures) -> tuple[list[str], list[list[str]]]:
    """What ``b`` saves over ``a``: mean view latency per scanline and per stage, action latency.
    Rows name lines along the scan (``view first`` ...), as the JSON does."""
    fa, fb = _fig(a), _fig(b)
    header = ["", fa.cfg.name, fb.cfg.name, "saved"]
    rows = []
    for p in POSITIONS:
        x, y = fa.view[p]["mean"], fb.view[p]["mean"]
        rows.append([f"view {p}", f"{x:.3f}", f"{y:.3f}", f"{x - y:+.3f}"])
    x, y = fa.action["all"]["mean"], fb.action["all"]["mean"]
    rows.append(["action all", f"{x:.3f}", f"{y:.3f}", f"{x - y:+.3f}"])
    for name in [n for n in fa.stages] + [n for n in fb.stages if n not in fa.stages]:
        ma = fa.stages[name]["all"] if name in fa.stages else 0.0
        mb = fb.stages[name]["all"] if name in fb.stages else 0.0
        rows.append([f"stage {name}", f"{ma:.3f}", f"{mb:.3f}", f"{ma - mb:+.3f}"])
    return header, rows


def compare_json(a: Budget | Figures, b: Budget | Figures) -> dict[str, Any]:
    _header, rows = compare_rows(a, b)
    return {"a": budget_json(a), "b": budget_json(b), "saved_ms": {r[0]: float(r[3]) for r in rows}}


def compare_title(a: Budget | Figures, b: Budget | Figures, overrides: list[str] | tuple[str, ...] = ()) -> str:
    fa, fb = _fig(a), _fig(b)
    head = f" on {fa.cfg.headset}" if fa.cfg.headset else ""
    sets = "".join(f" --set {s}" for s in overrides)
    return f"what {fb.cfg.name} saves over {fa.cfg.name}{head}{sets} (ms, means)"


def compare_table(a: Budget | Figures, b: Budget | Figures, overrides: list[str] | tuple[str, ...] = (),
                  width: int | None = None) -> str:
    header, rows = compare_rows(a, b)
    return render(compare_title(a, b, overrides), header, rows, notes=legend(), width=width, rule_after=(4,))


def markdown(header: list[str], rows: list[list[str]], title: str = "", notes_: list[str] | tuple[str, ...] = ()) -> str:
    """A GitHub markdown table (``|`` in cells escaped), then one paragraph per note."""
    def cell(x: str) -> str:
        return x.replace("|", "\\|").replace("\n", " ")
    lines = [f"**{title}**", ""] if title else []
    lines.append("| " + " | ".join(cell(h) for h in header) + " |")
    lines.append("| " + " | ".join("---" for _ in header) + " |")
    lines += ["| " + " | ".join(cell(c) for c in r) + " |" for r in rows]
    if notes_:
        lines.append("")
        lines += [f"* {n}" for n in notes_]
    return "\n".join(lines) + "\n"


# -- per-refresh CSV (PresentMon style) -------------------------------------------------------

_CSV_STAGES = (("input", "input_start", "input_end"), ("simulation", "sim_start", "sim_end"),
               ("late_input", "late_start", "late_end"), ("render_input", "rinput_start", "rinput_end"),
               ("render", "render_start", "render_end"), ("gpu_input", "ginput_start", "ginput_end"),
               ("gpu", "gpu_start", "gpu_end"))
#: Columns of ``--csv``: one row per displayed refresh; times in ms of simulated time, empty when
#: a stage did not run. ``frame`` is the frame the first scanned line shows (``frames``: how many
#: frames the refresh shows), ``new``: 1 when it was not on the previous refresh's last line.
CSV_FIELDS = ("pipeline", "refresh", "vsync_ms", "frame", "frames", "new",
              *[f"{name}_{end}_ms" for name, _a, _b in _CSV_STAGES for end in ("start", "end")],
              "present_ms", "warp_start_ms", "warp_end_ms",
              "photon_first_ms", "photon_last_ms", "view_first_ms", "view_last_ms",
              "action_first_ms", "action_last_ms", "age_first_ms", "age_last_ms")


class CsvWriter:
    """Writes the ``--csv`` rows of each measured chunk (:func:`latency.metrics.run_budget`'s
    ``on_chunk``) to an open text file."""

    def __init__(self, file: IO[str]) -> None:
        self._w = csv.writer(file, lineterminator="\n")
        self._w.writerow(CSV_FIELDS)
        self._prev_last: int | None = None

    def pipeline_start(self) -> None:
        self._prev_last = None

    def chunk(self, b: Budget, frame_base: int, first_refresh: int) -> None:
        import numpy as np

        cfg, log = b.cfg, b.log
        first_col, _mid, last_col = scan_picks(cfg, b.view.shape[1])
        fa = {name: log.frame_array(name) for _s, a_, b_ in _CSV_STAGES for name in (a_, b_)}
        present = log.frame_array("present")
        warp_mode = cfg.warp.mode != "none"             # then: the warp of the first scanned line

        def ms(x: int) -> str:
            return "" if x < 0 else f"{x / 1e6:.6f}"

        for i in range(b.view.shape[0]):
            row_ids = b.frame[i]
            f = int(row_ids[first_col])
            fid = f + frame_base
            new = int(self._prev_last is None or fid != self._prev_last)
            self._prev_last = int(row_ids[last_col]) + frame_base
            stage_cells = [ms(int(fa[n][f])) for _s, a_, b_ in _CSV_STAGES for n in (a_, b_)]
            wcells = ["", ""]
            if warp_mode and b.warp is not None:
                w = int(b.warp[i, first_col])
                wcells = [ms(int(log.warp_array("start")[w])), ms(int(log.warp_array("end")[w]))]
            self._w.writerow([cfg.name, first_refresh + i, ms(int(b.vsync[i])), fid, int(np.unique(row_ids).size), new,
                              *stage_cells, ms(int(present[f])), *wcells,
                              ms(int(b.photon[i, first_col])), ms(int(b.photon[i, last_col])),
                              f"{b.view[i, first_col] / 1e6:.6f}", f"{b.view[i, last_col] / 1e6:.6f}",
                              f"{b.action[i, first_col] / 1e6:.6f}", f"{b.action[i, last_col] / 1e6:.6f}",
                              f"{b.age[i, first_col] / 1e6:.6f}", f"{b.age[i, last_col] / 1e6:.6f}"])


def best_rows(rows: list[dict[str, Any]], by: str = "view_latency_ms.all.mean", n: int = 5) -> list[dict[str, Any]]:
    """The ``n`` sweep rows with the lowest ``by`` (ties in point order)."""
    have = [r for r in rows if isinstance(r.get(by), (int, float))]
    return sorted(have, key=lambda r: r[by])[:n]


def sweep_table(rows: list[dict[str, Any]], keys: tuple[str, ...] | list[str], n: int = 5,
                width: int | None = None) -> str:
    """The best points of a sweep (lowest mean view latency over every line), with their inputs,
    as text fitted to ``width``: the swept keys stay; content age, action latency, the p99 and
    the headset are left out first (in that order)."""
    best = best_rows(rows, n=n)
    header = ["pipeline", "headset", *keys, "view", "view p99", "action", "age"]

    def f(r: dict[str, Any], k: str) -> str:
        v = r.get(k)
        return "" if v is None else f"{v:.2f}"

    body = [[r["pipeline"], r["headset"] or "(own)", *[str(r.get(k)) for k in keys],
             f(r, "view_latency_ms.all.mean"), f(r, "view_latency_ms.all.p99"),
             f(r, "action_latency_ms.all.mean"), f(r, "content_age_ms.all.mean")] for r in best]
    k = len(keys)
    return render(f"best {len(best)} of {len(rows)} points (lowest mean view latency, every line; ms)", header, body,
                  width=width, text_columns=2, optional=(k + 5, k + 4, k + 3, 1),
                  what={k + 5: "content age", k + 4: "action latency", k + 3: "view p99", 1: "headset"},
                  hint="a wider terminal shows them; the Parquet file has every figure")
