"""Reports of measured budgets: JSON objects, rich tables, markdown tables, and comparisons.

All figures are milliseconds, rounded to 0.1 us in JSON; the same run gives the same bytes.
"""

from __future__ import annotations

import json
from typing import Any

from rich.table import Table

from latency.metrics import POSITIONS, Budget, stats

__all__ = [
    "budget_json", "dumps", "article_check", "stage_rows", "stage_table", "summary_rows",
    "summary_table", "compare_rows", "compare_table", "markdown", "TOLERANCE_MS",
]

TOLERANCE_MS = 0.5


def _ms(x: float) -> float:
    return round(x / 1e6, 4)


def budget_json(b: Budget) -> dict[str, Any]:
    """The JSON object of one budget (see the issue's field list)."""
    cfg = b.cfg
    out: dict[str, Any] = {
        "pipeline": cfg.name,
        "headset": cfg.headset or None,     # null: no headset given
        "frame_ms": round(cfg.display.period_ns / 1e6, 4),
        "frames": int(b.view.shape[0]),
        "lines": int(b.view.shape[1]),
        "scan": {"direction": cfg.scanout.direction, "eyes": cfg.scanout.eyes, "panel_lines": cfg.scan_lines},
        "seed": cfg.seed,
        "view_latency_ms": b.summary(b.view),
        "action_latency_ms": b.summary(b.action),
        "content_age_ms": b.summary(b.age),
        "frames_dropped": b.frames_dropped,
        "frames_repeated": b.frames_repeated,
        "warps_missed": b.warps_missed,
        "busy_wait_ms": _ms(b.busy_wait_ns),
        "stages": [{"name": n, "mean_ms": _ms(float(x.mean())), "p99_ms": stats(x)["p99"]} for n, x in b.stages.items()],
    }
    a = cfg.article
    if a.diagram:
        out["article"] = {"diagram": a.diagram, "top_ms": a.top_ms, "bottom_ms": a.bottom_ms,
                          "lowest_ms": a.lowest_ms, "highest_ms": a.highest_ms, "check": article_check(b)}
    return out


def dumps(objs: list[dict[str, Any]]) -> str:
    """One object for one pipeline, a list for several."""
    return json.dumps(objs[0] if len(objs) == 1 else objs, indent=2)


def article_check(b: Budget) -> str:
    """``"ok"`` when the run reproduces the article's range within ±0.5 ms, ``"off"`` when not,
    ``""`` when the config cites no figure. With a lowest/highest figure (tear lines, bands) the
    lowest scanline latency must match and no scanline may exceed the highest, and the top and
    bottom means must lie in the range; otherwise the top and bottom means must match."""
    a = b.cfg.article
    if a.top_ms is None or a.bottom_ms is None:
        return ""
    s = b.summary(b.view)
    top, bottom = s["top"]["mean"], s["bottom"]["mean"]
    tol = TOLERANCE_MS
    if a.lowest_ms is not None and a.highest_ms is not None:
        ok = (abs(s["all"]["min"] - a.lowest_ms) <= tol and s["all"]["max"] <= a.highest_ms + tol
              and all(a.top_ms - tol <= v <= a.bottom_ms + tol for v in (top, bottom)))
    else:
        ok = abs(top - a.top_ms) <= tol and abs(bottom - a.bottom_ms) <= tol
    return "ok" if ok else "off"


def _r(x: float | None) -> str:
    return "" if x is None else f"{x:.1f}"


def _span(lo: float | None, hi: float | None) -> str:
    return "" if lo is None or hi is None else f"{lo:g} – {hi:g}"


def stage_rows(b: Budget) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the one-pipeline table: a row per stage, then the total."""
    header = ["stage", "mean ms", "p99 ms", "top ms", "middle ms", "bottom ms"]
    rows = []
    for name, x in b.stages.items():
        pos = b.positions(x)
        rows.append([name, f"{x.mean() / 1e6:.3f}", f"{stats(x)['p99']:.3f}"] + [f"{pos[p].mean() / 1e6:.3f}" for p in POSITIONS[:3]])
    s = b.summary(b.view)
    rows.append(["view latency", f"{s['all']['mean']:.3f}", f"{s['all']['p99']:.3f}"] + [f"{s[p]['mean']:.3f}" for p in POSITIONS[:3]])
    for label, arr in (("action latency", b.action), ("content age", b.age)):
        t = b.summary(arr)
        rows.append([label, f"{t['all']['mean']:.3f}", f"{t['all']['p99']:.3f}"] + [f"{t[p]['mean']:.3f}" for p in POSITIONS[:3]])
    return header, rows


def _title(b: Budget) -> str:
    cfg = b.cfg
    head = f" on {cfg.headset}" if cfg.headset else ""
    extra = f"; busy-wait {b.busy_wait_ns / 1e6:.2f} ms/frame" if b.busy_wait_ns else ""
    return (f"{cfg.name}{head}: {b.view.shape[0]} refreshes of {cfg.display.period_ns / 1e6:.2f} ms, "
            f"{b.frames_dropped} dropped, {b.frames_repeated} repeated{extra}")


def _table(title: str, header: list[str], rows: list[list[str]], total_from: int | None = None) -> Table:
    t = Table(title=title, title_justify="left")
    for i, h in enumerate(header):
        t.add_column(h, justify="left" if i == 0 else "right")
    for i, r in enumerate(rows):
        t.add_row(*r, end_section=total_from is not None and i == total_from - 1)
    return t


def stage_table(b: Budget) -> Table:
    header, rows = stage_rows(b)
    return _table(_title(b), header, rows, total_from=len(b.stages))


def summary_rows(budgets: list[Budget], check: bool = True) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the side-by-side table: one row per pipeline, with the article's range.
    ``check=False`` (a headset or overrides changed the article's assumptions) leaves "match" empty."""
    header = ["pipeline", "article diagram", "article ms", "view top – bottom", "every line", "action top – bottom", "match"]
    rows = []
    for b in budgets:
        a = b.cfg.article
        v, act = b.summary(b.view), b.summary(b.action)
        rows.append([
            b.cfg.name, a.diagram, _span(a.top_ms, a.bottom_ms),
            f"{v['top']['mean']:.1f} – {v['bottom']['mean']:.1f}",
            f"{v['all']['min']:.1f} – {v['all']['max']:.1f}",
            f"{act['top']['mean']:.1f} – {act['bottom']['mean']:.1f}",
            {"ok": "yes", "off": "NO", "": ""}[article_check(b)] if check else "-",
        ])
    return header, rows


def summary_table(budgets: list[Budget], title: str, check: bool = True) -> Table:
    header, rows = summary_rows(budgets, check)
    return _table(title, header, rows)


def compare_rows(a: Budget, b: Budget) -> tuple[list[str], list[list[str]]]:
    """What ``b`` saves over ``a``: mean view latency per scanline and per stage, action latency."""
    header = ["", a.cfg.name, b.cfg.name, "saved"]
    rows = []
    sa, sb = a.summary(a.view), b.summary(b.view)
    for p in POSITIONS:
        rows.append([f"view {p}", f"{sa[p]['mean']:.3f}", f"{sb[p]['mean']:.3f}", f"{sa[p]['mean'] - sb[p]['mean']:+.3f}"])
    aa, ab = a.summary(a.action), b.summary(b.action)
    rows.append(["action all", f"{aa['all']['mean']:.3f}", f"{ab['all']['mean']:.3f}", f"{aa['all']['mean'] - ab['all']['mean']:+.3f}"])
    for name in [n for n in a.stages] + [n for n in b.stages if n not in a.stages]:
        ma = a.stages[name].mean() / 1e6 if name in a.stages else 0.0
        mb = b.stages[name].mean() / 1e6 if name in b.stages else 0.0
        rows.append([f"stage {name}", f"{ma:.3f}", f"{mb:.3f}", f"{ma - mb:+.3f}"])
    return header, rows


def compare_table(a: Budget, b: Budget) -> Table:
    header, rows = compare_rows(a, b)
    return _table(f"what {b.cfg.name} saves over {a.cfg.name} (ms, means)", header, rows, total_from=5)


def markdown(header: list[str], rows: list[list[str]], title: str = "") -> str:
    """A GitHub markdown table (``|`` in cells escaped)."""
    def cell(x: str) -> str:
        return x.replace("|", "\\|")
    lines = [f"**{title}**", ""] if title else []
    lines.append("| " + " | ".join(cell(h) for h in header) + " |")
    lines.append("| " + " | ".join("---" for _ in header) + " |")
    lines += ["| " + " | ".join(cell(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def sweep_table(rows: list[dict[str, Any]], keys: tuple[str, ...] | list[str], n: int = 5) -> Table:
    """The best points of a sweep (lowest mean view latency over every line), with their inputs."""
    from latency.sweep import best_rows

    best = best_rows(rows, n=n)
    t = Table(title=f"best {len(best)} of {len(rows)} points (lowest mean view latency, every line; ms)",
              title_justify="left")
    for h in ("pipeline", "headset", *keys):
        t.add_column(h, justify="left", overflow="fold")
    for h in ("view mean", "view p99", "action mean", "age mean"):
        t.add_column(h, justify="right")
    for r in best:
        def f(k: str) -> str:
            v = r.get(k)
            return "" if v is None else f"{v:.2f}"
        t.add_row(r["pipeline"], r["headset"] or "(own)", *[str(r.get(k)) for k in keys],
                  f("view_latency_ms.all.mean"), f("view_latency_ms.all.p99"),
                  f("action_latency_ms.all.mean"), f("content_age_ms.all.mean"))
    return t
