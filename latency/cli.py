"""``vr-latency``: latency budgets, ASCII timelines and comparisons of pipeline configs.

* ``vr-latency budget [PIPELINE ...]``: with no pipeline, the article's twelve strategies side
  by side with the article's ranges; with one, a row per stage; ``--json`` / ``--markdown`` /
  ``--plot FILE.png``.
* ``vr-latency timeline PIPELINE``: the article-style diagram of the simulated event log.
* ``vr-latency compare A B``: what B saves over A, per scanline and per stage.

Bad input is one line on stderr (``error: FILE: key.path: what``) and exit status 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from devices.errors import CommandLineParser, run_command
from latency.config import PipelineConfig, load_pipeline
from latency.errors import LatencyError
from latency.metrics import Budget, measure
from latency.pipeline import Model
from latency.report import (budget_json, compare_rows, compare_table, dumps, markdown, stage_rows,
                            stage_table, summary_rows, summary_table)
from latency.timeline import render_timeline

__all__ = ["main", "ARTICLE_ORDER"]

# the article's diagrams, in the article's order
ARTICLE_ORDER = (
    "carmack/vsync", "carmack/unsynchronized", "carmack/pipelined", "carmack/two-cpu",
    "carmack/minimal-gpu-buffering", "carmack/afr", "carmack/late-frame-scheduling",
    "carmack/view-bypass", "carmack/tiler-view-bypass", "carmack/late-input-view-bypass",
    "carmack/timewarp", "carmack/continuous-warp",
)


class _Progress:
    """A progress bar on stderr that appears only once the command has run for a second."""

    def __init__(self, total: int, clock=time.perf_counter, console: Console | None = None) -> None:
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
            self._bar = Progress(TextColumn("simulating"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                                 TimeRemainingColumn(), console=self._console or Console(stderr=True), transient=True)
            self._bar.start()
            self._task = self._bar.add_task("sim", total=self._total)
        if self._bar is not None:
            self._bar.update(self._task, completed=self._done + fraction)

    def next(self) -> None:
        self._done += 1

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()


def _common(p: argparse.ArgumentParser, frames: bool = True) -> None:
    p.add_argument("--headset", metavar="NAME|FILE", help="combine with a headset (sensor, scanout, display)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY.PATH=VALUE", help="override a config key (repeatable)")
    if frames:
        p.add_argument("--frames", type=int, help="measured refreshes (default: run.frames of the config)")
    p.add_argument("--seed", type=int, help="seed of the run's random generator (default: run.seed)")
    p.add_argument("--debug", action="store_true", help="show tracebacks")


def _parser() -> argparse.ArgumentParser:
    p = CommandLineParser(prog="vr-latency", description="Motion-to-photon latency budgets of VR pipelines (simulated).")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", required=True)
    b = sub.add_parser("budget", help="latency budget of pipelines (default: the article's twelve)")
    b.add_argument("pipelines", nargs="*", metavar="PIPELINE", help="pipeline name or TOML file")
    _common(b)
    out = b.add_mutually_exclusive_group()
    out.add_argument("--json", action="store_true", help="print JSON (one object, or a list for several pipelines)")
    out.add_argument("--markdown", action="store_true", help="print markdown tables")
    b.add_argument("--plot", metavar="FILE.png", help="write latency distributions and a Gantt chart")
    t = sub.add_parser("timeline", help="ASCII diagram of a pipeline in the article's style")
    t.add_argument("pipeline", metavar="PIPELINE")
    _common(t, frames=False)
    t.add_argument("--frames", type=int, default=1, metavar="N", help="consecutive frames to draw (default 1)")
    c = sub.add_parser("compare", help="what pipeline B saves over pipeline A")
    c.add_argument("a", metavar="A")
    c.add_argument("b", metavar="B")
    _common(c)
    c.add_argument("--json", action="store_true", help="print JSON")
    return p


def _configs(names: Sequence[str], args: argparse.Namespace, frames: int | None = None) -> list[PipelineConfig]:
    if frames is not None and frames < 1:
        raise LatencyError("--frames", f"must be >= 1, got {frames}")
    if args.seed is not None and args.seed < 0:
        raise LatencyError("--seed", f"must be >= 0, got {args.seed}")
    return [load_pipeline(n, headset=args.headset, sets=args.sets, frames=frames, seed=args.seed) for n in names]


def _run(cfgs: list[PipelineConfig]) -> list[Budget]:
    bar = _Progress(len(cfgs))
    try:
        out = []
        for cfg in cfgs:
            log = Model(cfg).run(progress=bar.update)
            out.append(measure(cfg, log))
            bar.next()
        return out
    finally:
        bar.close()


def _print(text: str) -> None:
    sys.stdout.write(text)
    sys.stdout.flush()


def _budget(args: argparse.Namespace) -> int:
    names = list(args.pipelines) or list(ARTICLE_ORDER)
    budgets = _run(_configs(names, args, args.frames))
    if args.plot:
        from latency.plot import write_plot
        write_plot(budgets, args.plot)
    if args.json:
        _print(dumps([budget_json(b) for b in budgets]) + "\n")
        return 0
    side_by_side = len(budgets) > 1
    check = not (args.headset or args.sets)     # the article's figures hold under its assumptions only
    title = ("The article's strategies, simulated (view latency: mean ms of the top and bottom scanline)"
             if not args.pipelines else "Pipelines (view latency: mean ms of the top and bottom scanline)")
    if args.markdown:
        if side_by_side:
            _print(markdown(*summary_rows(budgets, check), title=title))
        else:
            header, rows = stage_rows(budgets[0])
            _print(markdown(header, rows, title=budgets[0].cfg.name))
        return 0
    console = Console(width=max(Console().width, 150) if side_by_side else None)
    console.print(summary_table(budgets, title, check) if side_by_side else stage_table(budgets[0]))
    return 0


def _timeline(args: argparse.Namespace) -> int:
    if args.frames < 1:
        raise LatencyError("--frames", f"must be >= 1, got {args.frames}")
    (cfg,) = _configs([args.pipeline], args)
    (b,) = _run([cfg])
    _print(render_timeline(b, frames=args.frames))
    return 0


def _compare(args: argparse.Namespace) -> int:
    a, b = _run(_configs([args.a, args.b], args, args.frames))
    if args.json:
        header, rows = compare_rows(a, b)
        obj = {"a": budget_json(a), "b": budget_json(b),
               "saved_ms": {r[0]: float(r[3]) for r in rows}}
        _print(dumps([obj]) + "\n")
        return 0
    Console().print(compare_table(a, b))
    return 0


def _main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    return {"budget": _budget, "timeline": _timeline, "compare": _compare}[args.command](args)


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point: returns the exit status (2 on bad input)."""
    return run_command(_main, argv)
