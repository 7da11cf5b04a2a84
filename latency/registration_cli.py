"""``vr-latency registration``: replay a head trace through pipelines and report the registration
error per scanline (what the user sees wrong), next to the view latency.

``vr-latency registration [PIPELINE ...] --trace FILE [--headset NAME|FILE] [--predict MODE]
[--start S] [--seconds S] [--set key=value ...] [--seed N] [--json | --markdown]
[--plot FILE.png] [--render --out DIR]``

With no pipeline: the article's twelve strategies side by side. Hooked into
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
from latency.registration import POSITIONS, Result, registration
from latency.report import markdown, scan_order
from latency.textable import output_width, render
from latency.trace_input import PREDICTORS, load_input

__all__ = ["add_parser", "run", "report_json", "summary_rows"]

EXAMPLE_TRACE = "data/head/mmsys18-user1-quaternion.txt"


def add_parser(sub, formatter: type, common: Callable[..., None], epilog: Callable[[str], str]) -> argparse.ArgumentParser:
    """Add the ``registration`` subcommand to ``sub`` (the ``vr-latency`` subparsers)."""
    r = sub.add_parser(
        "registration", help="registration error (degrees, pixels) per scanline on a real head trace",
        formatter_class=formatter,
        description=textwrap.fill(
            "Closed loop: the head trace drives the pipeline model; every sampled scanline of every refresh "
            "shows the pose its frame was rendered or warped for, and its registration error is the angle "
            "to the true head orientation at its photon time (degrees, and pixels at the panel's centre). "
            "With no pipeline: the article's twelve strategies side by side.", width=78),
        epilog=epilog(f"""
            vr-latency registration --trace {EXAMPLE_TRACE}
            vr-latency registration --trace {EXAMPLE_TRACE} --wide
            vr-latency registration vsync timewarp --predict constant-velocity \\
              --trace {EXAMPLE_TRACE} --json
            vr-latency registration timewarp --headset cv1 --seconds 20 \\
              --trace data/imu/xio-fusion-sensor_data.csv
            vr-latency registration --start 60 --seconds 30 --plot registration.png \\
              --trace {EXAMPLE_TRACE}
            vr-latency registration timewarp --seconds 5 --render --out shown/ \\
              --trace {EXAMPLE_TRACE}
        """))
    r.add_argument("pipelines", nargs="*", metavar="PIPELINE", help="pipeline name or TOML file (default: the article's twelve)")
    r.add_argument("--trace", required=True, metavar="FILE",
                   help="head trace: any format vr-trace reads (pose traces as they are, IMU traces through m2p's fusion)")
    r.add_argument("--predict", default=None, choices=tuple(PREDICTORS), metavar="MODE",
                   help=f"predict each sensor read to the photon time it aims at: {', '.join(PREDICTORS)} "
                        f"(default: the pipeline's run.predict, none unless it says)")
    r.add_argument("--start", type=float, default=0.0, metavar="S", help="start of the stretch replayed, seconds from the trace's first sample (default 0)")
    r.add_argument("--seconds", type=float, metavar="S", help="length of the stretch replayed, seconds (default: to the trace's end)")
    common(r, frames=False)
    out = r.add_mutually_exclusive_group()
    out.add_argument("--json", action="store_true", help="print JSON: per pipeline registration_error_deg, registration_error_px, view_latency_ms")
    out.add_argument("--markdown", action="store_true", help="print a markdown table")
    r.add_argument("--stats", metavar="LIST", help="error statistics in the table, from p50,p95,p99,max,mean "
                   "(default p99: fits 80 columns)")
    r.add_argument("--wide", action="store_true", help="the same as --stats p50,p95,p99,max (about 150 columns)")
    r.add_argument("--plot", metavar="FILE.png", help="write heat maps of error by scanline and time, distributions, and head speed to a PNG")
    r.add_argument("--vmax", type=float, metavar="DEG", help="with --plot: the top of the heat maps' colour scale, "
                   "degrees (default: the run's largest, the same for every strategy)")
    r.add_argument("--render", action="store_true", help="put the real compositor in the loop: render, warp and compare images (needs --out)")
    r.add_argument("--out", metavar="DIR", help="with --render: folder for the per-refresh image error JSON, a PNG strip and an MP4")
    return r


STATS = ("p50", "p95", "p99", "max", "mean")
WIDE_STATS = ("p50", "p95", "p99", "max")


def parse_stats(text: str | None, wide: bool = False) -> tuple[str, ...]:
    """The error statistics the table shows: ``--stats p50,p95,p99,max`` (``--wide``: those four;
    default p99 alone, which fits 80 columns)."""
    if wide:
        return WIDE_STATS
    if text is None:
        return ("p99",)
    got = tuple(x.strip() for x in text.split(",") if x.strip())
    bad = [x for x in got if x not in STATS]
    if bad or not got:
        raise LatencyError("--stats", f"unknown statistic {bad[0]!r}; choose from {', '.join(STATS)}" if bad
                           else f"names no statistic; choose from {', '.join(STATS)}")
    return got


def summary_rows(results: list[Result], stats: tuple[str, ...] = ("p99",)) -> tuple[list[str], list[list[str]]]:
    """Header and rows, one per pipeline: the view latency (mean ms of the first and last line
    along the scan), then for each statistic in ``stats`` the registration error (degrees) at the
    first, middle and last line along the scan, and the p99 in pixels over every line."""
    _keys, (first, middle, last) = scan_order(results[0].cfg)
    header = ["pipeline", "view ms\nfirst–last"]
    for s in stats:
        header += [f"error {s} °\n{first}", f"\n{middle}", f"\n{last}"]
    header.append("p99 px\nall")
    streamed = any(r.extra.get("stream") for r in results)
    if streamed:
        header.append("past max\nwarp %")
    rows = []
    for r in results:
        v = r.view_latency_ms
        row = [r.pipeline, f"{v['first']['mean']:.1f}–{v['last']['mean']:.1f}"]
        for s in stats:
            row += [f"{r.error_deg[p][s]:.2f}" for p in ("first", "middle", "last")]
        row.append(f"{r.error_px['all']['p99']:.1f}")
        if streamed:
            st = r.extra.get("stream")
            row.append("-" if st is None else f"{100 * st['max_warp_share']:.1f}")
        rows.append(row)
    return header, rows


def _title(results: list[Result], sets: list[str]) -> str:
    r = results[0]
    over = f", {' '.join(sets)}" if sets else ""
    head = r.cfg.headset or "the pipelines' own displays"
    preds = sorted({x.predictor for x in results})
    pred = f"predictor {preds[0]}" if len(preds) == 1 else "each pipeline's own predictor"
    return (f"Registration error on {r.trace} ({r.start_s:.1f}–{r.end_s:.1f} s), {head}, {pred}{over}; "
            f"{r.px_per_deg:.1f} px/° at the centre{' (assumed 90° fov)' if r.px_assumed else ''}")


def report_json(results: list[Result], sets: list[str]) -> dict:
    """The ``--json`` object (``predictor``: the one every pipeline used, None when they differ:
    each pipeline's object names its own)."""
    r = results[0]
    preds = {x.predictor for x in results}
    return {"trace": r.trace, "span_s": [round(r.start_s, 6), round(r.end_s, 6)],
            "predictor": r.predictor if len(preds) == 1 else None,
            "headset": r.cfg.headset, "overrides": list(sets), "positions": list(POSITIONS),
            "pipelines": [x.to_json() for x in results]}


def run(args: argparse.Namespace, names: list[str], progress_factory) -> int:
    """Run ``vr-latency registration`` (``names``: the pipelines, defaulted by latency.cli)."""
    if args.render and not args.out:
        raise LatencyError("--render", "needs --out DIR (where the image error JSON, PNG strip and MP4 go)")
    if args.out and not args.render:
        raise LatencyError("--out", "is for --render's files; add --render")
    if args.seed is not None and args.seed < 0:
        raise LatencyError("--seed", f"must be >= 0, got {args.seed}")
    stats = parse_stats(args.stats, args.wide)
    if args.vmax is not None and not (args.vmax > 0 and math.isfinite(args.vmax)):
        raise LatencyError("--vmax", f"must be > 0 degrees, got {args.vmax!r}")
    if args.vmax is not None and not args.plot:
        raise LatencyError("--vmax", "is for --plot's heat maps; add --plot FILE.png")
    if args.render:
        from latency.registration_render import check_out_dir
        check_out_dir(args.out)
    # configs first: a bad pipeline or --set is reported before the trace is read
    from latency.config import load_pipeline
    cfgs = [load_pipeline(n, headset=args.headset, sets=args.sets, seed=args.seed) for n in names]
    noise = float(cfgs[0].values.get("sensor.noise_deg", 0.0) or 0.0)
    ti = load_input(args.trace, noise_deg=noise, seed=cfgs[0].seed)
    bar = progress_factory(len(names))
    renderer = None
    results = []
    try:
        if args.render:
            from latency.registration_render import Renderer
            renderer = Renderer(args.out)
        for name, cfg in zip(names, cfgs):
            trace_in = ti
            if float(cfg.values.get("sensor.noise_deg", 0.0) or 0.0) != noise or cfg.seed != cfgs[0].seed:
                trace_in = load_input(args.trace, noise_deg=float(cfg.values.get("sensor.noise_deg", 0.0)), seed=cfg.seed)
            hook = renderer.begin(cfg) if renderer is not None else None
            res = registration(name, trace_in, headset=args.headset, predict=args.predict, start_s=args.start,
                               seconds=args.seconds, sets=args.sets, seed=args.seed, progress=bar.update, on_chunk=hook)
            if renderer is not None:
                res.image_error = renderer.end(res)
            results.append(res)
            bar.next()
        if renderer is not None:
            written = renderer.write(results)
            for res in results:         # what the images say, and where they are (stderr: stdout stays clean)
                e = res.image_error
                print(f"{res.pipeline}: image error {e['mae_255']['p50']:.2f}/255 p50, {e['mae_255']['p95']:.2f} p95; "
                      f"PSNR {e['psnr_db']['p50']:.1f} dB p50, {e['psnr_db']['p5']:.1f} p5 (the worst 5 %), "
                      f"{e['refreshes']} refreshes", file=sys.stderr)
                if (k := e.get("codec")):
                    print(f"{res.pipeline}: codec {k['codec']}, {k['frames']} frames at {k['size_px'][0]}x{k['size_px'][1]}: "
                          f"encode {k['encode_ms']['p50']:.2f} ms p50, decode {k['decode_ms']['p50']:.2f} ms p50, "
                          f"PSNR {k['psnr_db']['p50']:.1f} dB p50", file=sys.stderr)
            for path in written:
                print(f"wrote {path}", file=sys.stderr)
    finally:
        bar.close()
        if renderer is not None:
            renderer.close()
    if args.plot:
        from latency.registration_plot import write_plot
        write_plot(results, args.plot, sets=list(args.sets), vmax=args.vmax)
        print(f"wrote the plot to {args.plot}", file=sys.stderr)
    if args.json:
        sys.stdout.write(json.dumps(report_json(results, list(args.sets)), indent=2) + "\n")
        return 0
    header, rows = summary_rows(results, stats)
    if args.markdown:
        sys.stdout.write(markdown(header, rows, title=_title(results, list(args.sets))))
        return 0
    # a terminal gets its own width, a pipe or a file the whole row (latency.textable)
    notes = ["registration error: the angle between the head orientation a line was drawn (or warped) for and "
             "the true one at its photon time, degrees (px: at the panel's centre); first, middle, last: sampled "
             "lines along the scan" + ("" if len(stats) > 1 else "; --wide or --stats p50,p95,p99,max for more")]
    for r in results:
        if (st := r.extra.get("stream")):
            notes.append(f"{r.pipeline}: streamed, server warp {st['server_warp']}, client warp {st['client_warp']}; "
                         f"{st['refreshes_past_max_warp']} of {r.refreshes} refreshes past client.max_warp_ms "
                         f"({st['max_warp_ms']:g} ms: {st['on_stale']})" +
                         (f", {st['black_refreshes']} black (not in the error)" if st["black_refreshes"] else ""))
    sys.stdout.write(render(_title(results, list(args.sets)), header, rows, notes=notes, width=output_width()))
    return 0
