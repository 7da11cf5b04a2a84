"""``vr-latency``: latency budgets, ASCII timelines and comparisons of pipeline configs.

* ``vr-latency budget [PIPELINE ...]``: with no pipeline, the article's twelve strategies side
  by side with the article's ranges; with one, a row per stage; ``--json`` / ``--markdown`` /
  ``--plot FILE.png``.
* ``vr-latency timeline PIPELINE``: the article-style diagram of the simulated event log.
* ``vr-latency compare A B``: what B saves over A, per scanline and per stage (``--json``,
  ``--markdown``, ``--plot``).
* ``vr-latency sweep SPEC.toml``: budgets over a grid of pipelines, headsets and keys on Dask,
  results as Parquet (latency/sweep.py).

``budget`` also writes ``--csv FILE`` (one row per displayed refresh) and ``--explain`` says what
the three figures are.

Bad input is one line on stderr (``error: FILE: key.path: what``) and exit status 2.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import textwrap
import time
from collections.abc import Sequence
from pathlib import Path

from rich.console import Console

import configs
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from devices.errors import CommandLineParser, run_command
from latency.config import MAX_FRAMES, PipelineConfig, load_pipeline
from latency.errors import LatencyError
from devices.atomic import atomic_write
from latency.metrics import Figures, measure, run_budget
from latency.pipeline import simulate
from latency.report import (CsvWriter, budget_json, compare_json, compare_rows, compare_table, compare_title, dumps,
                            legend, markdown, notes, stage_rows, stage_table, summary_rows, summary_table,
                            sweep_table, title)
from latency.textable import output_width, wrap
from latency.timeline import MAX_TIMELINE_FRAMES, frames_shown, render_timeline

__all__ = ["main", "ARTICLE_ORDER"]

# the article's diagrams, in the article's order
ARTICLE_ORDER = (
    "carmack/vsync", "carmack/unsynchronized", "carmack/pipelined", "carmack/two-cpu",
    "carmack/minimal-gpu-buffering", "carmack/afr", "carmack/late-frame-scheduling",
    "carmack/view-bypass", "carmack/tiler-view-bypass", "carmack/late-input-view-bypass",
    "carmack/timewarp", "carmack/continuous-warp",
)


class _Progress:
    """A progress bar on stderr that appears only once the command has run for a second, and
    only on a terminal."""

    def __init__(self, total: int, clock=time.perf_counter, console: Console | None = None, label: str = "simulating") -> None:
        self._label = label
        self._clock = clock
        self._t0 = clock()
        self._total = total
        self._done = 0
        self._bar: Progress | None = None
        self._task = None
        self._console = console

    @property
    def shown(self) -> bool:
        return self._bar is not None

    def update(self, fraction: float) -> None:
        if self._bar is None and self._clock() - self._t0 > 1.0:
            if self._console is None:
                self._console = Console(stderr=True)
            if not self._console.is_terminal:   # a bar in a file or pipe is only a stray blank line
                return
            self._bar = Progress(TextColumn(self._label), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                                 TimeRemainingColumn(), console=self._console, transient=True)
            self._bar.start()
            self._task = self._bar.add_task("sim", total=self._total)
        if self._bar is not None:
            self._bar.update(self._task, completed=self._done + fraction)

    def next(self) -> None:
        self._done += 1

    def set(self, done: int) -> None:
        """``done`` of the total are finished (the sweep's points)."""
        self._done = done
        self.update(0.0)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()


def _names(kind: str) -> str:
    """The shipped config names of a kind, wrapped for a help text."""
    return textwrap.fill(", ".join(configs.names(kind)), width=76, initial_indent="  ", subsequent_indent="  ",
                         break_on_hyphens=False)


def _wrap(text: str) -> str:
    return textwrap.fill(text, width=78)


def _epilog(examples: str) -> str:
    return (f"examples:\n{textwrap.indent(textwrap.dedent(examples).strip(), '  ')}\n\n"
            f"pipelines (a name, or any pipeline TOML file):\n{_names('pipelines')}\n"
            f"headsets (a name, or any headset TOML file):\n{_names('headsets')}\n\n"
            "--set KEY.PATH=VALUE overrides one config key, in its unit (ms, Hz, px), e.g.\n"
            "  --set display.refresh_hz=90 --set gpu.draw_ms=5.5\n"
            "  --set 'gpu.draw_ms={dist=\"normal\",mean_ms=9,sd_ms=0.5}'\n"
            "Every key, its unit, default and limits: docs/config.md. Reports are in ms.")


def _common(p: argparse.ArgumentParser, frames: bool = True) -> None:
    p.add_argument("--headset", metavar="NAME|FILE",
                   help="combine with a headset: its sensor, scanout and display sections replace the pipeline's")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY.PATH=VALUE",
                   help="override a config key in its unit, e.g. display.refresh_hz=90 (repeatable; keys: docs/config.md)")
    if frames:
        p.add_argument("--frames", type=int, metavar="N",
                       help=f"measured display refreshes, after the warm-up (default: run.frames of the config, "
                            f"240; at most {MAX_FRAMES:,}: an hour at 277 Hz)")
    p.add_argument("--seed", type=int, help="seed of the run's random generator, >= 0 (default: run.seed)")
    p.add_argument("--debug", action="store_true", help="show tracebacks")


def _parser() -> argparse.ArgumentParser:
    raw = argparse.RawDescriptionHelpFormatter
    p = CommandLineParser(
        prog="vr-latency", formatter_class=raw,
        description=_wrap("Motion-to-photon latency budgets of VR pipelines, simulated in integer nanoseconds and "
                    "reported in milliseconds per scanline (first, middle and last along the scan) and per stage."),
        epilog=_epilog("""
            vr-latency budget                           # the article's twelve strategies
            vr-latency budget timewarp --headset dk2 --json
            vr-latency budget vsync --set display.refresh_hz=90 --frames 900
            vr-latency timeline late-input-view-bypass  # the article-style diagram
            vr-latency compare vsync timewarp           # what time warp saves, in ms
            vr-latency budget --help                    # help of one command
        """))
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    b = sub.add_parser("budget", help="latency budget of pipelines (default: the article's twelve)", formatter_class=raw,
                       description=_wrap("View latency, action latency and content age (ms) of each pipeline; with one "
                                   "pipeline, a row per stage adding up to the view latency."),
                       epilog=_epilog("""
                           vr-latency budget              # the twelve, checked against the article
                           vr-latency budget timewarp continuous-warp --markdown
                           vr-latency budget timewarp --headset cv1 --json --frames 900
                           vr-latency budget vsync --set gpu.draw_ms=9 --plot budget.png
                           vr-latency budget my-pipeline.toml --seed 7
                           vr-latency budget timewarp --headset cv1 --camera-fps 240
                           vr-latency budget vsync --camera-fps 120 --camera-line first --json
                       """))
    b.add_argument("pipelines", nargs="*", metavar="PIPELINE", help="pipeline name or TOML file (default: the article's twelve)")
    _common(b)
    out = b.add_mutually_exclusive_group()
    out.add_argument("--json", action="store_true", help="print JSON (one object, or a list for several pipelines); figures in ms")
    out.add_argument("--markdown", action="store_true", help="print markdown tables")
    b.add_argument("--plot", metavar="FILE.png", help="write latency distributions and a Gantt chart to a PNG file")
    b.add_argument("--csv", metavar="FILE", help="write one row per displayed refresh (PresentMon style: frame shown, "
                                               "stage starts and ends, photon times, latencies; docs/latency.md)")
    b.add_argument("--explain", action="store_true", help="say what view latency, action latency and content age are, and stop")
    cam = b.add_argument_group("what a camera would have measured (docs/measure.md)")
    cam.add_argument("--camera-fps", type=float, metavar="FPS",
                     help="model a frame-counting camera at FPS frames/s: motions at random times, the wait "
                          "for the pipeline's next sample, the camera's frames (JSON: camera)")
    cam.add_argument("--camera-line", choices=("first", "middle", "last"), metavar="LINE",
                     help="scan position the camera watches, along the scan: first, middle or last "
                          "(default middle; needs --camera-fps)")
    t = sub.add_parser("timeline", help="ASCII diagram of a pipeline in the article's style", formatter_class=raw,
                       description=_wrap("Lanes CPU1, CPU2, GPU, WARP and VID; letters I (input), S (simulation), R (render), "
                                   "G (GPU), W (warp), V (scanout). One character is one millisecond, | is a vsync, "
                                   "- a wait; the dots under the lanes span from the sensor sample to the photon. "
                                   "A streamed pipeline adds, in pipeline order, UP (U: the pose going up to the "
                                   "server's game in CPU and GPU), SRV (C: server compositor), ENC (E: encoder), "
                                   "NET (N: the frame coming down) and DEC (D: decoder) before the client's WARP."),
                       epilog=_epilog("""
                           vr-latency timeline vsync
                           vr-latency timeline pipelined --frames 3
                           vr-latency timeline timewarp --headset dk2
                           vr-latency timeline streaming/wifi6-alvr --frames 2
                       """))
    t.add_argument("pipeline", metavar="PIPELINE", help="pipeline name or TOML file")
    _common(t, frames=False)
    t.add_argument("--frames", type=int, default=1, metavar="N",
                   help=f"consecutive frames to draw (default 1; at most the frames the run shows, "
                        f"and at most {MAX_TIMELINE_FRAMES})")
    c = sub.add_parser("compare", help="what pipeline B saves over pipeline A", formatter_class=raw,
                       description=_wrap("Per scanline (first, middle, last along the scan, all) and per stage: A's latency, B's, and "
                                   "what B saves (ms; negative: B is slower)."),
                       epilog=_epilog("""
                           vr-latency compare vsync timewarp
                           vr-latency compare pipelined view-bypass --headset dk2 --json
                       """))
    c.add_argument("a", metavar="A", help="the reference pipeline (name or TOML file)")
    c.add_argument("b", metavar="B", help="the pipeline compared with A (name or TOML file)")
    _common(c)
    cout = c.add_mutually_exclusive_group()
    cout.add_argument("--json", action="store_true", help="print JSON; figures in ms")
    cout.add_argument("--markdown", action="store_true", help="print a markdown table")
    c.add_argument("--plot", metavar="FILE.png", help="write both pipelines' distributions and Gantt charts to a PNG file")
    w = sub.add_parser("sweep", help="budget runs over a grid of pipelines, headsets and keys, on Dask", formatter_class=raw,
                       description=_wrap("Runs every point of SPEC.toml (pipelines x headsets x grid keys, or a seeded "
                                   "sample) as a budget run on Dask distributed (an embedded local cluster, or the "
                                   "one at --scheduler) and writes one Parquet row per point: the grid keys, "
                                   "pipeline, headset, seed and every budget --json figure flattened with dots. "
                                   "Spec format: docs/latency.md#sweeps."),
                       epilog=_epilog("""
                           vr-latency sweep configs/sweeps/late-scheduling-vs-view-bypass.toml \\
                             --plot sweep.png
                           vr-latency sweep my.toml --workers 2 --out my.parquet
                           vr-latency sweep my.toml --set sensor.rate_hz=500 --set report.lines=33
                           vr-latency sweep my.toml --scheduler tcp://127.0.0.1:8786 --resume
                       """))
    w.add_argument("spec", metavar="SPEC.toml", help="the sweep spec (TOML)")
    where = w.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on an existing Dask cluster (default: a local one)")
    where.add_argument("--workers", type=int, metavar="N", help="worker processes of the local cluster (default: one per core)")
    w.add_argument("--out", metavar="RESULTS.parquet",
                   help="results file (default: the spec's name with .parquet, in the working directory)")
    w.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY.PATH=VALUE",
                   help="override a config key at every point, in its unit (repeatable; not a swept key)")
    w.add_argument("--resume", action="store_true", help="keep the points already in --out, run only the others")
    w.add_argument("--plot", metavar="FILE.png", help="a figure per swept key: view latency against it, one line per pipeline")
    w.add_argument("--debug", action="store_true", help="show tracebacks")
    from latency import registration_cli   # the closed loop's subcommand lives in its own module
    registration_cli.add_parser(sub, raw, _common, _epilog)
    from latency import movement_cli       # movement onset and effective latency (docs/measure.md)
    movement_cli.add_parser(sub, raw, _common, _epilog)
    from latency import measure_cli        # measure-rig and measure-video
    measure_cli.add_parsers(sub, raw, _common, _epilog)
    return p


def _configs(names: Sequence[str], args: argparse.Namespace, frames: int | None = None) -> list[PipelineConfig]:
    if frames is not None and frames < 1:
        raise LatencyError("--frames", f"must be >= 1, got {frames}")
    if args.seed is not None and args.seed < 0:
        raise LatencyError("--seed", f"must be >= 0, got {args.seed}")
    return [load_pipeline(n, headset=args.headset, sets=args.sets, frames=frames, seed=args.seed) for n in names]


def _run(cfgs: list[PipelineConfig], csv_file: str | None = None, plot: bool = False,
         taps: Sequence | None = None) -> list[Figures]:
    """Run and measure each config, streamed (bounded memory); with ``csv_file``, its per-refresh
    rows are written as the run goes, to a temporary file renamed into place at the end.
    ``taps``: one object per config whose ``chunk`` also sees each chunk (--camera-fps)."""
    bar = _Progress(len(cfgs))

    def runs(writer: CsvWriter | None) -> list[Figures]:
        out = []
        for i, cfg in enumerate(cfgs):
            if writer is not None:
                writer.pipeline_start()
            hooks = [h for h in (writer.chunk if writer else None, taps[i].chunk if taps else None) if h is not None]

            def on_chunk(b, base: int, first: int, hooks=hooks) -> None:
                for h in hooks:
                    h(b, base, first)

            out.append(run_budget(cfg, progress=bar.update, on_chunk=on_chunk if hooks else None, bands=plot))
            bar.next()
        return out

    try:
        if csv_file is None:
            return runs(None)
        result: list[list[Figures]] = []
        atomic_write(csv_file, lambda f: result.append(runs(CsvWriter(f))), error=LatencyError)
        return result[0]
    finally:
        bar.close()


def _print(text: str) -> None:
    sys.stdout.write(text)
    sys.stdout.flush()


def _wrote(what: str, path: str) -> None:
    """Say where a file went (stderr, so JSON and markdown on stdout stay clean)."""
    print(f"wrote {what} to {path}", file=sys.stderr)


def _budget(args: argparse.Namespace) -> int:
    if args.explain:
        width = output_width()
        _print("".join(f"{line}\n" for text in legend() for line in wrap(text, width)))
        return 0
    names = list(args.pipelines) or list(ARTICLE_ORDER)
    if args.camera_line is not None and args.camera_fps is None:
        raise LatencyError("--camera-line", "needs --camera-fps FPS (the camera whose reading is modelled)")
    from latency.measure_model import LineTap, check_fps
    check_fps(args.camera_fps)
    cfgs = _configs(names, args, args.frames)
    taps = [LineTap(c, args.camera_line or "middle") for c in cfgs] if args.camera_fps is not None else None
    budgets = _run(cfgs, args.csv, plot=bool(args.plot), taps=taps)
    cams = [t.result(args.camera_fps) for t in taps or []]      # the model of a camera, on the same run
    cam_notes = [f"{c.pipeline}: {c.note()}" if len(cams) > 1 else c.note() for c in cams]
    if args.csv:
        _wrote("one row per displayed refresh", args.csv)
    if args.plot:
        from latency.plot import write_plot
        write_plot(budgets, args.plot)
        _wrote("the plot", args.plot)
    if args.json:
        objs = [budget_json(b) for b in budgets]
        for o, c in zip(objs, cams):
            o["camera"] = c.camera_json()
        _print(dumps(objs) + "\n")
        return 0
    side_by_side = len(budgets) > 1
    check = not (args.headset or args.sets)     # the article's figures hold under its assumptions only
    head = f" on {budgets[0].cfg.headset}" if args.headset else ""
    sets = "".join(f" --set {x}" for x in args.sets)
    what = "The article's strategies, simulated" if not args.pipelines else "Pipelines"
    title_ = (f"{what}{head}{sets}: view and action latency, mean ms of the first and last scanline in scan order"
              + ("" if len({b.cfg.scanout.direction for b in budgets}) > 1 else
                 f" ({budgets[0].cfg.scanout.direction.replace('-', ' ')})"))
    if args.markdown:
        if side_by_side:
            header, rows = summary_rows(budgets, check)
            _print(markdown(header, rows, title=title_, notes_=[f"{b.cfg.name}: {n}" for b in budgets for n in notes(b)]
                            + cam_notes + legend()))
        else:
            header, rows = stage_rows(budgets[0])
            _print(markdown(header, rows, title=title(budgets[0], args.sets), notes_=notes(budgets[0]) + cam_notes + legend()))
        return 0
    width = output_width()
    _print(summary_table(budgets, title_, check, width, extra=cam_notes) if side_by_side else stage_table(budgets[0], args.sets, width, extra=cam_notes))
    return 0


def _timeline(args: argparse.Namespace) -> int:
    if not 1 <= args.frames <= MAX_TIMELINE_FRAMES:
        raise LatencyError("--frames", f"must be between 1 and {MAX_TIMELINE_FRAMES} frames, got {args.frames}")
    (cfg,) = _configs([args.pipeline], args)
    b = measure(cfg, simulate(cfg))
    shown = frames_shown(b)
    if args.frames > shown:
        raise LatencyError("--frames", f"the run shows only {shown} frames in its {cfg.frames} measured refreshes; "
                                       f"ask for at most {shown}, or raise them with --set run.frames=N")
    _print(render_timeline(b, frames=args.frames, width=output_width()))
    return 0


def _compare(args: argparse.Namespace) -> int:
    a, b = _run(_configs([args.a, args.b], args, args.frames), plot=bool(args.plot))
    if args.plot:
        from latency.plot import write_plot
        write_plot([a, b], args.plot)
        _wrote("the plot", args.plot)
    if args.json:
        _print(dumps([compare_json(a, b)]) + "\n")
        return 0
    if args.markdown:
        header, rows = compare_rows(a, b)
        _print(markdown(header, rows, title=compare_title(a, b, args.sets), notes_=legend()))
        return 0
    _print(compare_table(a, b, args.sets, output_width()))
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from latency.sweep import load_spec, run_sweep

    if args.workers is not None and args.workers < 1:
        raise LatencyError("--workers", f"must be >= 1, got {args.workers}")
    out = args.out or Path(args.spec).with_suffix(".parquet").name     # in the working directory
    if not out.endswith(".parquet"):
        raise LatencyError("--out", f"must end in .parquet, got {out!r}")
    if args.plot and not args.plot.lower().endswith(".png"):
        raise LatencyError("--plot", f"must end in .png, got {args.plot!r}")
    for opt, path in (("--out", out), ("--plot", args.plot)):
        folder = Path(path).parent if path else None
        if folder is not None and not folder.is_dir():
            raise LatencyError(opt, f"{path}: no such folder {str(folder)!r}")
    spec = load_spec(args.spec, sets=args.sets)   # every point checked before anything runs or is written
    bar = _Progress(len(spec.points), label="sweeping")
    try:
        rows = run_sweep(spec, out, scheduler=args.scheduler, workers=args.workers, resume=args.resume,
                         progress=lambda done, total: bar.set(done), command=shlex.join(["vr-latency", *args.argv]))
    finally:
        bar.close()
    _print(sweep_table(rows, spec.keys, width=output_width()))
    _wrote(f"{len(rows)} rows", out)
    if args.plot:
        from latency.plot import write_sweep_plot
        write_sweep_plot(rows, spec.keys, args.plot)
        _wrote("the plot", args.plot)
    return 0


def _main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    args.argv = list(argv)          # the command line, as a sweep's results record it
    if args.command == "registration":
        from latency import registration_cli
        return registration_cli.run(args, list(args.pipelines) or list(ARTICLE_ORDER), _Progress)
    if args.command == "movement":
        from latency import movement_cli
        return movement_cli.run(args, list(args.pipelines) or list(ARTICLE_ORDER), _Progress)
    if args.command in ("measure-rig", "measure-video"):
        from latency import measure_cli
        return measure_cli.run(args, _Progress)
    return {"budget": _budget, "timeline": _timeline, "compare": _compare, "sweep": _sweep}[args.command](args)


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point: returns the exit status (2 on bad input)."""
    return run_command(_main, argv)
