"""``vr-latency movement``: movement onset latency and effective latency through the movement,
from the closed loop on a head trace (latency/movement.py).

``vr-latency movement [PIPELINE ...] --trace FILE [--predict MODE[,MODE...]] [--headset H]
[--set KEY=VALUE ...] [--start S] [--seconds S] [--still-deg-s D] [--still-ms MS]
[--onset-deg D] [--within-ms MS] [--window-ms MS] [--json | --markdown] [--plot FILE.png]``

A strategy is a pipeline with a predictor; with no pipeline, the article's twelve. Hooked into
:mod:`latency.cli` by :func:`add_parser` and :func:`run`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import textwrap
from collections.abc import Callable


from latency.errors import LatencyError
from latency.movement import SINCE_MS, Movement, OnsetRule, load_config, movement
from latency.report import markdown
from latency.textable import output_width, render
from latency.trace_input import PREDICTORS, load_input

__all__ = ["add_parser", "run", "report_json", "summary_rows", "write_plot", "figure"]

EXAMPLE_TRACE = "data/head/mmsys18-user1-quaternion.txt"
#: columns of the table: effective latency at these times since onset (ms)
TABLE_SINCE = (0, 100, 300)


def add_parser(sub, formatter: type, common: Callable[..., None], epilog: Callable[[str], str]) -> argparse.ArgumentParser:
    """Add the ``movement`` subcommand to ``sub`` (the ``vr-latency`` subparsers)."""
    d = OnsetRule()
    r = sub.add_parser(
        "movement", help="movement onset latency and effective latency on a head trace",
        formatter_class=formatter,
        description=textwrap.fill(
            "Closed loop on a head trace, at the middle line along the scan. Movement onsets: the head "
            f"still (below {d.still_deg_s:g} deg/s, over 10 ms, for {d.still_ms:g} ms), then {d.onset_deg:g} "
            f"deg from rest within {d.within_ms:g} ms (the true onset: that instant). Onset latency: true "
            f"onset until the display is the same {d.onset_deg:g} deg from rest. Effective latency at a time "
            "since onset: the lag that best aligns displayed with true orientation in a "
            f"{d.window_ms:g} ms window there. A strategy is a pipeline and a predictor; with no "
            "pipeline, the article's twelve. docs/measure.md.", width=78),
        epilog=epilog(f"""
            vr-latency movement timewarp --trace {EXAMPLE_TRACE}
            vr-latency movement vsync timewarp --predict none,constant-velocity \\
                --trace {EXAMPLE_TRACE} --plot movement.png
            vr-latency movement timewarp --headset cv1 \\
                --trace data/imu/xio-fusion-sensor_data.csv --json
            vr-latency movement vsync --onset-deg 5 --still-ms 300 \\
                --trace {EXAMPLE_TRACE}
        """))
    r.add_argument("pipelines", nargs="*", metavar="PIPELINE",
                   help="pipeline name or TOML file (default: the article's twelve)")
    r.add_argument("--trace", required=True, metavar="FILE",
                   help="head trace: any format vr-trace reads (IMU traces through m2p's fusion)")
    r.add_argument("--predict", default=None, metavar="MODE[,MODE]",
                   help=f"predictors, comma-separated, each a strategy with every pipeline: "
                        f"{', '.join(PREDICTORS)} (default: each pipeline's run.predict, "
                        f"none unless it says)")
    r.add_argument("--start", type=float, default=0.0, metavar="S",
                   help="start of the stretch replayed, s from the trace's first sample (default 0)")
    r.add_argument("--seconds", type=float, metavar="S", help="length of the stretch replayed, s (default: to the end)")
    g = r.add_argument_group("movement onsets (the rule, on the true orientation)")
    g.add_argument("--still-deg-s", type=float, default=d.still_deg_s, metavar="D",
                   help=f"still: angular speed below D deg/s (default {d.still_deg_s:g})")
    g.add_argument("--still-ms", type=float, default=d.still_ms, metavar="MS",
                   help=f"still for at least MS ms before the movement (default {d.still_ms:g})")
    g.add_argument("--onset-deg", type=float, default=d.onset_deg, metavar="D",
                   help=f"onset: D deg from rest, on head and display alike (default {d.onset_deg:g})")
    g.add_argument("--within-ms", type=float, default=d.within_ms, metavar="MS",
                   help=f"the onset within MS ms of the rest, or no onset (default {d.within_ms:g})")
    g.add_argument("--window-ms", type=float, default=d.window_ms, metavar="MS",
                   help=f"window of the effective latency's fit (default {d.window_ms:g})")
    common(r, frames=False)
    out = r.add_mutually_exclusive_group()
    out.add_argument("--json", action="store_true",
                     help="print JSON: per strategy onsets, onset_latency_ms, effective_latency_ms")
    out.add_argument("--markdown", action="store_true", help="print a markdown table")
    r.add_argument("--plot", metavar="FILE.png", help="write effective latency against time since onset to a PNG")
    return r


def _predictors(text: str | None) -> list[str | None]:
    """The --predict list; [None] (each pipeline's own run.predict) when not given."""
    if text is None:
        return [None]
    names = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in names if x not in PREDICTORS]
    if not names or bad:
        raise LatencyError("--predict", f"unknown predictor {(bad or [text])[0]!r}; choose from {', '.join(PREDICTORS)}")
    return list(dict.fromkeys(names))


def _at(m: Movement, since: float) -> float:
    i = list(m.since_ms).index(float(since))
    col = m.effective_ns[:, i]
    col = col[[math.isfinite(x) for x in col]]
    return float(col.mean()) / 1e6 if col.size else math.nan


_SHORT = {"none": "none", "constant-velocity": "velocity", "constant-acceleration": "accel."}


def summary_rows(results: list[Movement]) -> tuple[list[str], list[list[str]]]:
    """Header and rows: per strategy (pipeline, predictor) the onsets used, the mean view latency,
    the onset latency (mean ± std) and the mean effective latency at :data:`TABLE_SINCE` ms after
    onset (ms)."""
    header = ["pipeline", "predict", "onsets", "view", "onset\nmean ± sd", *[f"eff\n{s}" for s in TABLE_SINCE]]
    rows = []
    for m in results:
        s = m.to_json()["onset_latency_ms"]
        onset = "-" if s["mean"] is None else f"{s['mean']:.1f} ± {s['std']:.1f}"
        rows.append([m.pipeline, _SHORT[m.predictor], str(m.onset_ns.size), f"{m.view_latency_ms:.1f}", onset,
                     *[f"{_at(m, t):.1f}" for t in TABLE_SINCE]])
    return header, rows


def _title(results: list[Movement], sets: list[str]) -> str:
    m = results[0]
    over = f", {' '.join(sets)}" if sets else ""
    head = m.cfg.headset or "the pipelines' own displays"
    return (f"Movement latency (ms) on {m.trace}, {head}{over}, middle line along the scan: onset latency, "
            f"and effective latency (eff) N ms after onset; means over onsets")


def _caption(results: list[Movement]) -> list[str]:
    m = results[0]
    out = [f"onsets: {m.rule.says()} (found {m.found}; used: those with the whole analysis span in the run)",
           "model: a measurement of movements at random times would read "
           + "; ".join(f"{r.strategy} {r.model_ms['mean']:.1f} ± {r.model_ms['std']:.1f}" for r in results)]
    return out


def report_json(results: list[Movement], sets: list[str]) -> dict:
    """The ``--json`` object: the trace, the onset rule, and one object per strategy."""
    m = results[0]
    return {"trace": m.trace, "headset": m.cfg.headset or None, "overrides": list(sets), "line": "middle",
            "rule": m.rule.json(), "since_onset_ms": [float(s) for s in SINCE_MS],
            "pipelines": [r.to_json() for r in results]}


def figure(results: list[Movement], sets: list[str] | tuple[str, ...] = ()):
    """The matplotlib figure of :func:`write_plot` (the caller closes it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 5.5))
    for i, m in enumerate(results):
        e = m.effective_json()
        x = [p["since_onset_ms"] for p in e]
        colour = f"C{i}" if len(results) <= 10 else plt.cm.tab20(i % 20)
        ax.plot(x, [p["mean"] for p in e], color=colour, lw=1.6, label=f"{m.strategy} ({m.onset_ns.size} onsets)")
        ax.plot(x, [p["p50"] for p in e], color=colour, lw=0.9, ls="--")
        ax.axhline(m.view_latency_ms, color=colour, lw=0.7, ls=":")
    m = results[0]
    over = f", {' '.join(sets)}" if sets else ""
    ax.set_title(f"Effective latency through the movement: {m.trace}\n{m.cfg.headset or 'own displays'}{over}, "
                 f"middle line; mean solid, p50 dashed, view latency dotted", fontsize=10)
    ax.set_xlabel("time since movement onset (ms)")
    ax.set_ylabel("effective latency (ms)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def write_plot(results: list[Movement], path: str, sets: list[str] | tuple[str, ...] = ()) -> None:
    """Effective latency (mean over onsets, solid; p50 dashed) against time since onset, one
    colour per strategy, the view latency dotted, to a PNG written atomically."""
    from latency.plot import save_png      # matplotlib only when a plot is asked for

    fig = figure(results, sets)
    save_png(fig, path)


def run(args: argparse.Namespace, names: list[str], progress_factory) -> int:
    """Run ``vr-latency movement`` (``names``: the pipelines, defaulted by latency.cli)."""
    if args.seed is not None and args.seed < 0:
        raise LatencyError("--seed", f"must be >= 0, got {args.seed}")
    if args.plot and not args.plot.lower().endswith(".png"):
        raise LatencyError("--plot", f"must end in .png, got {args.plot!r}")
    predictors = _predictors(args.predict)
    rule = OnsetRule(args.still_deg_s, args.still_ms, args.onset_deg, args.within_ms, args.window_ms).check()
    cfgs = [load_config(n, args.headset, args.sets, args.seed) for n in names]     # bad configs before the trace
    noise = float(cfgs[0].values.get("sensor.noise_deg", 0.0) or 0.0)
    ti = load_input(args.trace, noise_deg=noise, seed=cfgs[0].seed)
    bar = progress_factory(len(cfgs) * len(predictors))
    results = []
    try:
        for cfg in cfgs:
            trace_in = ti
            if float(cfg.values.get("sensor.noise_deg", 0.0) or 0.0) != noise or cfg.seed != cfgs[0].seed:
                trace_in = load_input(args.trace, noise_deg=float(cfg.values.get("sensor.noise_deg", 0.0)), seed=cfg.seed)
            for pred in predictors:
                results.append(movement(cfg, trace_in, predict=pred, start_s=args.start, seconds=args.seconds,
                                        rule=rule, progress=bar.update))
                bar.next()
    finally:
        bar.close()
    if args.plot:
        write_plot(results, args.plot, sets=list(args.sets))
        print(f"wrote the plot to {args.plot}", file=sys.stderr)
    if args.json:
        sys.stdout.write(json.dumps(report_json(results, list(args.sets)), indent=2) + "\n")
        return 0
    header, rows = summary_rows(results)
    if args.markdown:
        sys.stdout.write(markdown(header, rows, title=_title(results, list(args.sets)), notes_=_caption(results)))
        return 0
    sys.stdout.write(render(_title(results, list(args.sets)), header, rows, notes=_caption(results),
                            width=output_width(), text_columns=2))
    return 0
