"""The daemon's subcommands of ``warpd``: ``serve``, ``demo-client``, ``stats`` (parsers in warp.cli)."""

from __future__ import annotations

import argparse
import json
import os
import sys
import textwrap
import time
import tomllib
from pathlib import Path

from warp.errors import WarpError

__all__ = ["serve", "demo_client", "stats", "stream_server", "stream_key", "parse_metrics_address", "SERVE_DEFAULTS"]

SERVE_DEFAULTS = {"headset": "dk2", "tracker": "synthetic", "mode": "rotation", "continuous": 0, "predict": "velocity",
                  "sink": "null", "pattern": None, "metrics": None, "frames": None, "stats_out": None, "socket": None, "set": [],
                  "latency_tester": None, "tester_at": "middle", "pipeline": "warpd", "seed": 1,
                  "source": None, "key": None, "net_delay_ms": 0.0, "net_jitter_ms": 0.0, "loss": 0.0}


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
    from warp.daemon.trackers import check_tracker_spec
    from warp.gl_limits import check_image_size
    from warp.sinks import check_output_file, check_sink, open_sink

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
    if o["pattern"] is not None and o["pattern"] != "rig":
        raise WarpError("--pattern", f"must be rig, got {o['pattern']!r}")
    display = load_display(o["headset"], o["set"])
    o["net_given"] = any(getattr(a, k, None) is not None for k in ("net_delay_ms", "net_jitter_ms", "loss"))
    o["realtime"] = bool(getattr(a, "realtime", False))
    stream_args = _stream_options(o, display)
    metrics_addr = parse_metrics_address(o["metrics"]) if o["metrics"] else None
    stats_out = Path(o["stats_out"]) if o["stats_out"] else None
    if stats_out is not None and stats_out.suffix != ".json":
        raise WarpError("--stats-out", f"must name a .json file (the CSV goes beside it), got {o['stats_out']!r}")
    # every path is checked before the GL context, the tracker or the first refresh (item 9)
    for path in ([stats_out, stats_out.with_suffix(".csv")] if stats_out is not None else []):
        if (problem := check_output_file(path)):
            raise WarpError(f"--stats-out {o['stats_out']}", f"{path}: {problem}" if path != stats_out else problem)
    check_sink(o["sink"])
    check_tracker_spec(o["tracker"])
    socket_path = Path(o["socket"]) if o["socket"] else default_socket_path()
    if len(os.fsencode(socket_path)) > 107:
        raise WarpError(f"--socket {socket_path}", "longer than 107 bytes (the sun_path limit)")
    if os.path.lexists(socket_path) and not socket_path.is_socket():
        raise WarpError(f"--socket {socket_path}", "exists and is not a socket; remove it or choose another --socket")
    # llvmpipe (no GPU): rasterise on the refresh loop's own thread. Its worker threads would run at
    # ordinary priority and wake late under load; at the sizes a CPU renderer keeps up with they buy
    # nothing (bench/warpd_daemon.py). Set LP_NUM_THREADS yourself to override.
    os.environ.setdefault("LP_NUM_THREADS", "0")
    hook = _latency_tester(o, display) if o["latency_tester"] else None
    ctx = create_context()
    tracker = sink = metrics = daemon = None
    try:
        check_image_size(ctx, display.spec.width_px, display.spec.height_px, "display size")
        sink = open_sink(o["sink"], 2 * display.spec.width_px, display.spec.height_px, display.refresh_hz)
        tracker, head = _start_tracker(o["tracker"], bool(getattr(a, "realtime", False)))
        if metrics_addr is not None:
            from warp.daemon.metrics import MetricsServer

            metrics = MetricsServer(*metrics_addr, period_ms=display.period_ns / 1e6)
            _log(f"warpd: metrics on http://{metrics.host}:{metrics.port}/ (/metrics for Prometheus)")
        opts = ServeOptions(socket_path, mode=o["mode"], bands=bands, predict=o["predict"], frames=o["frames"],
                            stats_out=stats_out, log=_log, realtime=bool(getattr(a, "realtime", False)),
                            pattern=o["pattern"])
        stream = None
        if stream_args is not None:
            from warp.stream.source import NetworkSource

            stream = NetworkSource(**stream_args, log=_log)
        daemon = Daemon(ctx, display, tracker, opts, sink=sink, head=head, metrics=metrics, latency_test=hook, stream=stream)
        sink = hook = None  # the daemon closes them
        if stream is not None:
            stream.start()
        stats = daemon.run()
        causes = ", ".join(f"{k} {v}" for k, v in stats["miss_causes"].items() if v)
        _log(f"warpd: {stats['refreshes']} refreshes, {stats['missed']} missed{f' ({causes})' if causes else ''}, "
             f"{stats['new_frames']} new frames, {stats['rewarped']} re-warped, {stats['faded']} faded, "
             f"{stats['clients_dropped']} clients dropped" + (f"; stats in {stats_out}" if stats_out else ""))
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
        ctx.release()
    return 0


def _stream_options(o: dict, display) -> dict | None:
    """The network source's arguments (``--source``, ``--key``, ``--net-*``), checked before
    anything starts; None without ``--source``."""
    net = {"--net-delay-ms": o["net_delay_ms"], "--net-jitter-ms": o["net_jitter_ms"], "--loss": o["loss"]}
    if o["source"] is None:
        if o["key"] is not None:
            raise WarpError("--key", "is the stream's key: give --source tcp://HOST:PORT with it")
        for name, v in net.items():
            if v:
                raise WarpError(name, "emulates the stream's link: give --source tcp://HOST:PORT with it")
        return None
    from warp.stream.auth import load_key
    from warp.stream.link import LinkSpec
    from warp.stream.source import parse_source

    host, port = parse_source(o["source"])
    if o["key"] is None:
        raise WarpError("--key", "a stream needs the shared key file (--key FILE; make one with warpd stream-key FILE)")
    key = load_key(o["key"])
    link = LinkSpec.from_ms(o["net_delay_ms"], o["net_jitter_ms"], o["loss"])
    # any --net-* option (0 too: the like-for-like baseline) runs the connection through the relay
    emulated = link if o.get("net_given") or link.active else None
    return {"host": host, "port": port, "key": key, "size": (display.spec.width_px, display.spec.height_px),
            "uplink": emulated, "downlink": emulated, "seed": o["seed"], "realtime": bool(o.get("realtime"))}


def stream_server(a: argparse.Namespace) -> int:
    """``warpd stream-server``: render, encode and send frames at the poses a daemon sends up."""
    import signal

    from warp.context import create_context
    from warp.daemon import load_display
    from warp.stream.auth import load_key
    from warp.stream.server import StreamServer, parse_address

    host, port = parse_address(a.listen, "--listen")
    key = load_key(a.key)
    if a.frames is not None and a.frames < 1:
        raise WarpError("--frames", f"must be a positive integer, got {a.frames}")
    display = load_display(a.headset or "dk2", a.set)
    os.environ.setdefault("LP_NUM_THREADS", "1")
    ctx = create_context()
    server = None
    try:
        server = StreamServer(ctx, display, key, host, port, bitrate_mbps=a.bitrate, slices=a.slices, log=_log)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: server.request_stop())
        _log(f"warpd stream-server: listening on {server.host}:{server.port} ({display.name}, {server.w}x{server.h} per eye, "
             f"{a.bitrate:g} Mbit/s, {a.slices} slice{'s' if a.slices != 1 else ''})")
        server.serve(frames=a.frames)
        _log(f"warpd stream-server: {server.frames_sent} frames sent, {server.refused} peers dropped")
    finally:
        if server is not None:
            server.close()
        ctx.release()
    return 0


def stream_key(a: argparse.Namespace) -> int:
    """``warpd stream-key FILE``: a new shared key, mode 0600."""
    from warp.stream.auth import create_key

    create_key(a.file)
    _log(f"warpd stream-key: wrote {a.file} (mode 0600); give the same file to both ends")
    return 0


def _start_tracker(spec: str, realtime: bool):
    """(running tracker, SyntheticHead or None): in a process of its own publishing into a pose
    ring (warp.daemon.tracker_process), or on a thread with warp.daemon.trackers.IN_PROCESS."""
    from warp.daemon import trackers
    from warp.daemon.server import REALTIME_PRIORITY

    if trackers.IN_PROCESS:
        source, head = trackers.open_tracker_source(spec)
        try:
            return trackers.start_tracker(source), head
        except BaseException:
            source.close()
            raise
    from warp.daemon.tracker_process import TrackerProcess

    head = trackers.check_tracker_spec(spec)
    # one step below the loop, as its thread was (one step above measured no fresher poses here:
    # bench/RESULTS-warpd.md, and it would take the CPU from a warp in progress)
    return TrackerProcess(spec, realtime=realtime, priority=REALTIME_PRIORITY - 1).start(), head


DEMO_THREADS = 1
"""llvmpipe rasteriser threads the demo client uses unless told (``--threads``, or
LP_NUM_THREADS already set): one, so on a small machine the client does not take every core from
the daemon it is meant to exercise."""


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
    from warp.client import ClientError, WarpClient, eye_views

    for name, v in (("--render-ms", a.render_ms), ("--stall-ms", a.stall_ms)):
        if not 0 <= v <= 10_000:
            raise WarpError(name, f"must be within 0..10000 ms, got {v}")
    if a.stall_every < 0:
        raise WarpError("--stall-every", f"must be >= 0, got {a.stall_every}")
    if a.frames is not None and a.frames < 1:
        raise WarpError("--frames", f"must be >= 1, got {a.frames}")
    threads = getattr(a, "threads", None)
    if threads is not None and not 0 <= threads <= 256:
        raise WarpError("--threads", f"must be within 0..256, got {threads}")
    scene_name = getattr(a, "scene", "test")
    if threads is not None or "LP_NUM_THREADS" not in os.environ:
        os.environ["LP_NUM_THREADS"] = str(DEMO_THREADS if threads is None else threads)
    ctx = scene = None
    if scene_name != "none":                 # --scene none: no GL at all, the frame costs only time
        from warp.context import create_context
        from warp.scene import Scene

        ctx = create_context()
    woke_to_display: list[int] = []
    work: list[int] = []
    try:
        scene = Scene(ctx) if ctx is not None else None
        frames = stalls = 0
        with WarpClient.connect(a.socket, name="demo-client") as c:
            _log(f"warpd demo-client: {c.width}x{c.height} per eye at {float(c.refresh_hz):g} Hz, scene {scene_name}, "
                 f"LP_NUM_THREADS={os.environ['LP_NUM_THREADS']}")
            try:
                while a.frames is None or frames < a.frames:
                    state = c.wait_frame()
                    woke = time.monotonic_ns()
                    head = c.locate(state.predictedDisplayTime)
                    views = eye_views(head, c.fov)
                    i = c.acquire()
                    img = c.color(i)
                    if scene is not None:
                        for e, v in enumerate(views):
                            img[e] = scene.render(v.pose, v.fov, c.width, c.height).color
                    else:
                        img[...] = 32                 # a cleared image: dark grey, opaque
                        img[..., 3] = 255
                    if a.render_ms:
                        time.sleep(a.render_ms / 1e3)
                    frames += 1
                    if a.stall_every and frames % a.stall_every == 0:
                        time.sleep(a.stall_ms / 1e3)
                        stalls += 1
                    c.release(i)
                    c.end_frame(state, i, views)
                    # Monado's app pacer's view: from the wait's return to the frame delivered
                    work.append(time.monotonic_ns() - woke)
                    woke_to_display.append(state.predictedDisplayTime - woke)
            except KeyboardInterrupt:
                pass
            except ClientError as err:
                if "the daemon closed the connection" not in err.what or frames == 0:
                    raise
                _log("warpd demo-client: the daemon stopped")   # the end when no --frames was given
        _log(f"warpd demo-client: {frames} frames, {stalls} stalls")
        if getattr(a, "json", False):
            print(json.dumps(demo_summary(frames, stalls, woke_to_display, work, scene_name, os.environ["LP_NUM_THREADS"])), flush=True)
    finally:
        if scene is not None:
            scene.release()
        if ctx is not None:
            ctx.release()
    return 0


def demo_summary(frames: int, stalls: int, wake_to_display_ns: list[int], work_ns: list[int], scene: str, threads: str) -> dict:
    """``warpd demo-client --json``: its frames, and per frame ``wake_to_display_ms`` (wake-up to
    the predicted display time it was given) and ``work_ms`` (wake-up to the frame delivered:
    end_frame answered), each {p50, p99, max, mean}."""
    from warp.daemon.records import percentiles_ms

    return {"frames": frames, "stalls": stalls, "scene": scene, "lp_num_threads": threads,
            "wake_to_display_ms": percentiles_ms(wake_to_display_ns), "work_ms": percentiles_ms(work_ns)}


def _table(s: dict) -> str:
    def ms(d: dict) -> str:
        return "-" if d.get("mean") is None else f"{d['p50']:.3f} / {d['p99']:.3f} / {d['max']:.3f}"

    causes = s.get("miss_causes") or {}
    why = ", ".join(f"{k} {v}" for k, v in causes.items() if v) or "-"
    shown = s.get("shown") or {}
    rows = [("refreshes", s["refreshes"]), ("new frames", s["new_frames"]), ("re-warped", s["rewarped"]),
            ("missed (repeats)", s["missed"]), ("  by cause", why), ("faded", s["faded"]),
            ("black / no frame", f"{shown.get('black', 0)} / {shown.get('none', s.get('no_frame', 0))}"),
            ("feasible", {True: "yes", False: "no: the warp cannot fit (see the serve log)"}.get(s.get("feasible"), "-")),
            ("compositor budget ms", s.get("comp_time_ms", "-")), ("clients", s.get("clients", "-")),
            ("clients dropped (total)", s["clients_dropped"]),
            ("warp ms p50 / p99 / max", ms(s["warp_ms"])), ("wake jitter ms p50 / p99 / max", ms(s["wake_jitter_ms"])),
            ("pose-to-photon ms p50 / p99 / max", ms(s["pose_to_photon_ms"]))]
    lt = s.get("latency_test")
    if lt:
        rows.append(("latency tester", _tester_cell(lt)))
    w = max(len(r[0]) for r in rows)
    out = ["warpd, last second"]
    for k, v in rows:                  # a long value (every miss cause at once) wraps within 80 columns
        lines = textwrap.wrap(str(v), 80 - w - 4) or [""]
        out.append(f"  {k:<{w}}  {lines[0]}")
        out.extend(f"  {'':<{w}}  {line}" for line in lines[1:])
    return "\n".join(out)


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
