"""The daemon's subcommands of ``warpd``: ``serve``, ``demo-client``, ``stats`` (parsers in warp.cli)."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import tomllib
from pathlib import Path

from warp.errors import WarpError

__all__ = ["serve", "demo_client", "stats", "parse_metrics_address", "SERVE_DEFAULTS"]

SERVE_DEFAULTS = {"headset": "dk2", "tracker": "synthetic", "mode": "rotation", "continuous": 0, "predict": "velocity",
                  "sink": "null", "metrics": None, "frames": None, "stats_out": None, "socket": None, "set": [],
                  "latency_tester": None, "tester_at": "middle", "pipeline": "warpd", "seed": 1}


def _log(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def parse_metrics_address(text: str) -> tuple[str, int]:
    """'HOST:PORT' (or ':PORT', HOST 127.0.0.1) → (host, port)."""
    host, sep, port = text.rpartition(":")
    host = host or "127.0.0.1"
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise WarpError("--metrics", f"expected HOST:PORT (e.g. 127.0.0.1:9321), got {text!r}")
    return host.strip("[]"), int(port)


def _options(a: argparse.Namespace) -> dict:
    """The serve options: defaults, then --config's [serve] table, then the command line."""
    opts = dict(SERVE_DEFAULTS)
    if a.config:
        from devices.files import file_problem

        path = Path(a.config)
        if (problem := file_problem(path, "config file")):
            raise WarpError(a.config, problem)
        try:
            table = tomllib.loads(path.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise WarpError(a.config, f"malformed TOML: {err}") from None
        serve = table.get("serve", {})
        if not isinstance(serve, dict) or set(table) - {"serve"}:
            raise WarpError(a.config, "must hold one [serve] table")
        for k, v in serve.items():
            key = k.replace("-", "_")
            if key not in opts:
                raise WarpError(f"{a.config}: serve.{k}", f"unknown option; known: {', '.join(sorted(opts))}")
            opts[key] = v
    for key in opts:
        v = getattr(a, key, None)
        if key == "set":
            opts["set"] = list(opts["set"]) + list(a.set)
        elif v is not None:
            opts[key] = v
    return opts


def serve(a: argparse.Namespace) -> int:
    from warp.context import create_context
    from warp.daemon import Daemon, ServeOptions, default_socket_path, load_display
    from warp.daemon.trackers import open_tracker_source, start_tracker
    from warp.gl_limits import check_image_size
    from warp.sinks import open_sink

    o = _options(a)
    if o["frames"] is not None and not (isinstance(o["frames"], int) and o["frames"] >= 1):
        raise WarpError("--frames", f"must be a positive integer, got {o['frames']!r}")
    bands = int(o["continuous"] or 0)
    if bands < 0:
        raise WarpError("--continuous", f"must be a positive number of bands, got {bands}")
    if o["mode"] not in ("rotation", "forward-depth", "reverse-depth"):
        raise WarpError("--mode", f"must be rotation, forward-depth or reverse-depth, got {o['mode']!r}")
    if o["predict"] not in ("velocity", "none"):
        raise WarpError("--predict", f"must be velocity or none, got {o['predict']!r}")
    display = load_display(o["headset"], o["set"])
    metrics_addr = parse_metrics_address(o["metrics"]) if o["metrics"] else None
    stats_out = Path(o["stats_out"]) if o["stats_out"] else None
    if stats_out is not None and stats_out.suffix != ".json":
        raise WarpError("--stats-out", f"must name a .json file (the CSV goes beside it), got {o['stats_out']!r}")
    if stats_out is not None and not stats_out.resolve().parent.is_dir():
        raise WarpError("--stats-out", f"the folder of {o['stats_out']!r} does not exist")
    socket_path = Path(o["socket"]) if o["socket"] else default_socket_path()
    # llvmpipe (no GPU): rasterise on the refresh loop's own thread. Its worker threads would run at
    # ordinary priority and wake late under load; at the sizes a CPU renderer keeps up with they buy
    # nothing (bench/warpd_daemon.py). Set LP_NUM_THREADS yourself to override.
    os.environ.setdefault("LP_NUM_THREADS", "0")
    hook = _latency_tester(o, display) if o["latency_tester"] else None
    ctx = create_context()
    source = tracker = sink = metrics = daemon = None
    try:
        check_image_size(ctx, display.spec.width_px, display.spec.height_px, "display size")
        sink = open_sink(o["sink"], 2 * display.spec.width_px, display.spec.height_px, display.refresh_hz)
        source, head = open_tracker_source(o["tracker"])
        tracker = start_tracker(source)
        if metrics_addr is not None:
            from warp.daemon.metrics import MetricsServer

            metrics = MetricsServer(*metrics_addr, period_ms=display.period_ns / 1e6)
            _log(f"warpd: metrics on http://{metrics.host}:{metrics.port}/ (/metrics for Prometheus)")
        opts = ServeOptions(socket_path, mode=o["mode"], bands=bands, predict=o["predict"], frames=o["frames"],
                            stats_out=stats_out, log=_log, realtime=bool(getattr(a, "realtime", False)))
        daemon = Daemon(ctx, display, tracker, opts, sink=sink, head=head, metrics=metrics, latency_test=hook)
        sink = hook = None  # the daemon closes them
        stats = daemon.run()
        _log(f"warpd: {stats['refreshes']} refreshes, {stats['missed']} missed, {stats['new_frames']} new frames, "
             f"{stats['rewarped']} re-warped, {stats['faded']} faded, {stats['clients_dropped']} clients dropped"
             + (f"; stats in {stats_out}" if stats_out else ""))
        if daemon.latency_test is not None and not daemon.latency_test.tests and not daemon.latency_test.errors:
            _log(f"warpd: latency tester: stopped before a test completed ({daemon.latency_test.procedure.state})")
    finally:
        if hook is not None:
            hook.close()
        if sink is not None:
            sink.close()
        if metrics is not None:
            metrics.close()
        if tracker is not None:
            try:
                tracker.stop()
            except Exception:  # noqa: BLE001 - its error was reported in the stats already
                pass
        elif source is not None:
            source.close()
        ctx.release()
    return 0


def _latency_tester(o: dict, display):
    """The latency-tester hook of ``--latency-tester``: the model's figure first (a child
    process, ~1 s), then the device opened (a one-line error when absent)."""
    import numpy as np

    from devices.errors import DeviceError
    from devices.latency_tester import open_tester, tester_path
    from warp.daemon.latency_test import TesterHook, model_prediction, patch_geometry

    try:
        tester_path(o["latency_tester"])                  # bad options before anything starts
    except DeviceError as err:
        raise WarpError(err.where, err.what) from None
    patch_geometry(display, o["tester_at"])
    if not isinstance(o["seed"], int):
        raise WarpError("--seed", f"must be an integer, got {o['seed']!r}")
    model = model_prediction(o["pipeline"], o["headset"], list(o["set"]), o["tester_at"])
    _log(f"warpd: model {model['pipeline']}: view latency {model['view_latency_ms']:.2f} ms at the {o['tester_at']} scan position")
    try:
        tester = open_tester(o["latency_tester"])
    except DeviceError as err:
        raise WarpError(err.where, err.what) from None
    return TesterHook(tester, display, rng=np.random.default_rng(o["seed"]), at=o["tester_at"], model=model, log=_log)


def demo_client(a: argparse.Namespace) -> int:
    from warp.client import WarpClient, eye_views
    from warp.context import create_context
    from warp.scene import Scene

    for name, v in (("--render-ms", a.render_ms), ("--stall-ms", a.stall_ms)):
        if not 0 <= v <= 10_000:
            raise WarpError(name, f"must be within 0..10000 ms, got {v}")
    if a.stall_every < 0:
        raise WarpError("--stall-every", f"must be >= 0, got {a.stall_every}")
    if a.frames is not None and a.frames < 1:
        raise WarpError("--frames", f"must be >= 1, got {a.frames}")
    ctx = create_context()
    try:
        scene = Scene(ctx)
        frames = stalls = 0
        with WarpClient.connect(a.socket, name="demo-client") as c:
            _log(f"warpd demo-client: {c.width}x{c.height} per eye at {float(c.refresh_hz):g} Hz")
            try:
                while a.frames is None or frames < a.frames:
                    state = c.wait_frame()
                    head = c.locate(state.predictedDisplayTime)
                    views = eye_views(head, c.fov)
                    i = c.acquire()
                    img = c.color(i)
                    for e, v in enumerate(views):
                        img[e] = scene.render(v.pose, v.fov, c.width, c.height).color
                    if a.render_ms:
                        time.sleep(a.render_ms / 1e3)
                    frames += 1
                    if a.stall_every and frames % a.stall_every == 0:
                        time.sleep(a.stall_ms / 1e3)
                        stalls += 1
                    c.release(i)
                    c.end_frame(state, i, views)
            except KeyboardInterrupt:
                pass
        _log(f"warpd demo-client: {frames} frames, {stalls} stalls")
        scene.release()
    finally:
        ctx.release()
    return 0


def _table(s: dict) -> str:
    def ms(d: dict) -> str:
        return "-" if d.get("mean") is None else f"{d['p50']:.3f} / {d['p99']:.3f} / {d['max']:.3f}"

    rows = [("refreshes", s["refreshes"]), ("new frames", s["new_frames"]), ("re-warped", s["rewarped"]),
            ("missed", s["missed"]), ("faded", s["faded"]), ("clients", s.get("clients", "-")),
            ("clients dropped (total)", s["clients_dropped"]),
            ("warp ms p50 / p99 / max", ms(s["warp_ms"])), ("wake jitter ms p50 / p99 / max", ms(s["wake_jitter_ms"])),
            ("pose-to-photon ms p50 / p99 / max", ms(s["pose_to_photon_ms"]))]
    lt = s.get("latency_test")
    if lt:
        rows.append(("latency tester", _tester_cell(lt)))
    w = max(len(r[0]) for r in rows)
    return "warpd, last second\n" + "\n".join(f"  {k:<{w}}  {v}" for k, v in rows)


def _tester_cell(lt: dict) -> str:
    """The latency test in one cell: the last result (tester / daemon / model ms), else its state."""
    if lt.get("error"):
        return f"failed ({lt['state']})"
    if not lt.get("tests"):
        return lt["state"]
    t = lt["tests"][-1]
    d, m = t.get("daemon") or {}, t.get("model") or {}
    return (f"{t['measured_ms']:.1f} ms / daemon {d.get('decision_to_photon_ms', float('nan')):.1f}"
            f" / model {m.get('view_latency_ms', float('nan')):.1f}")


def stats(a: argparse.Namespace) -> int:
    from warp.client import request_stats

    while True:
        s = request_stats(a.socket)
        print(json.dumps(s) if a.json else _table(s), flush=True)
        if not a.watch:
            return 0
        time.sleep(1.0)
