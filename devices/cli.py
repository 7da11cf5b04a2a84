"""vr-trace: inspect, convert, fuse, plot, replay and record head-tracking traces;
measure prediction error; list trackers. Status goes to stderr, results to
stdout."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence

import numpy as np

from devices.errors import CommandLineParser, DeviceError, run_command
from devices.readers import FORMATS, load_trace
from devices.atomic import atomic_write
from devices.replay import MAX_SPEED, MIN_SPEED, check_speed
from devices.trace_format import Trace, write_trace

__all__ = ["main", "trace_info"]

EPILOG = """examples:
  vr-trace info data/imu/xio-fusion-sensor_data.csv --json
  vr-trace fuse imu.csv --out poses.csv
  vr-trace predict-error poses.csv --horizon-ms 20 --json
  vr-trace record 'serial:/dev/ttyUSB0?framing=teapot' --out head.csv \\
                  --duration 10
  vr-trace record dk2 --out dk2.npz --duration 30
"""


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(_main, argv)


def _add_input(p: argparse.ArgumentParser, name: str = "trace", help_: str = "trace file") -> None:
    p.add_argument(name, help=f"{help_} (m2p CSV/.npz, x-io CSV, EuRoC IMU CSV, Corbillon log)")
    p.add_argument("--format", choices=FORMATS, help="input format (default: from the header line)")
    p.add_argument("--repair-time", action="store_true",
                   help="drop samples whose timestamp repeats or goes backwards (reported on stderr) "
                        "instead of failing")


def _examples(*lines: str) -> dict:
    """add_parser keywords for a subcommand whose --help ends with these example lines."""
    return {"epilog": "examples:\n" + "".join(f"  {ln}\n" for ln in lines),
            "formatter_class": argparse.RawDescriptionHelpFormatter}


def _parser() -> argparse.ArgumentParser:
    ap = CommandLineParser(prog="vr-trace", description=__doc__, epilog=EPILOG,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    p = sub.add_parser("info", help="samples, duration, rate, gaps, angular velocity of a trace",
                       **_examples("vr-trace info data/imu/xio-fusion-sensor_data.csv",
                                   "vr-trace info head.npz --json      # duration in s, rates in Hz, deg/s"))
    _add_input(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("fuse", help="fuse an IMU trace into a pose trace",
                       **_examples("vr-trace fuse imu.csv --out poses.csv",
                                   "vr-trace fuse imu.csv --out poses.npz --mag   # magnetometer for yaw"))
    _add_input(p, help_="IMU trace")
    p.add_argument("--out", required=True, help="pose trace to write (.csv or .npz)")
    p.add_argument("--mag", action="store_true", help="use the magnetometer for yaw when the trace has one")

    p = sub.add_parser("convert", help="convert any readable trace to m2p CSV or .npz (by OUT's extension)",
                       **_examples("vr-trace convert data/imu/xio-fusion-sensor_data.csv xio.csv",
                                   "vr-trace convert head.txt head.npz --format corbillon"))
    _add_input(p, "input", "trace to read")
    p.add_argument("output", help="file to write: .npz, else m2p CSV")

    p = sub.add_parser("plot", help="plot a trace to a PNG",
                       **_examples("vr-trace plot imu.csv --out imu.png     # gyro deg/s, accel m/s², mag µT",
                                   "vr-trace plot poses.csv --out poses.png # yaw/pitch/roll deg, |ω| deg/s"))
    _add_input(p)
    p.add_argument("--out", required=True, help="PNG file to write")

    p = sub.add_parser("predict-error", help="angular error of holding vs predicting the pose H ms ahead",
                       **_examples("vr-trace predict-error poses.csv --horizon-ms 20        # errors in degrees",
                                   "vr-trace predict-error imu.csv --horizon-ms 45 --method acceleration \\",
                                   "                       --smooth-ms 10 --json"))
    _add_input(p, help_="pose or IMU trace")
    p.add_argument("--horizon-ms", type=float, required=True, help="prediction horizon, ms (> 0, at most 60000)")
    p.add_argument("--method", choices=("velocity", "acceleration"), default="velocity",
                   help="constant angular velocity (default) or constant angular acceleration")
    p.add_argument("--smooth-ms", type=float, default=20.0,
                   help="time constant of the angular-velocity smoothing, ms (default 20; 0 = none)")
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("record", help="record a tracker or a replayed trace to a trace file",
                       **_examples("vr-trace record 'serial:/dev/ttyUSB0?framing=teapot' --out head.csv \\",
                                   "                --duration 10",
                                   "vr-trace record dk2 --out dk2.npz --samples 5000",
                                   "vr-trace record imu.csv --out copy.csv --fast --loop --duration 60"))
    p.add_argument("source", help="dk1 | dk2 | serial:URL?framing=teapot|hatire | a trace file (replayed)")
    p.add_argument("--out", required=True, help="trace file to write (.csv or .npz); written as FILE.partial until done")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds of sample time")
    p.add_argument("--samples", type=int, metavar="N", help="stop after N samples (>= 1)")
    g = p.add_argument_group("replaying a trace")
    g.add_argument("--speed", type=float, default=1.0,
                   help=f"playback speed factor, {MIN_SPEED:g}..{MAX_SPEED:g} (default 1 = real time)")
    g.add_argument("--fast", action="store_true", help="as fast as possible, no pacing")
    g.add_argument("--loop", action="store_true", help="loop the trace (stop with --duration/--samples/Ctrl-C)")
    g.add_argument("--format", choices=FORMATS, help="input format of a trace source")
    g.add_argument("--repair-time", action="store_true",
                   help="drop samples whose timestamp repeats or goes backwards instead of failing")

    p = sub.add_parser("replay", help="replay a trace to stdout as m2p CSV, paced to the clock",
                       **_examples("vr-trace replay imu.csv --speed 0.5 | head   # half real time",
                                   "vr-trace replay poses.csv --fast --samples 100 > first100.csv"))
    _add_input(p)
    p.add_argument("--speed", type=float, default=1.0,
                   help=f"playback speed factor, {MIN_SPEED:g}..{MAX_SPEED:g} (default 1 = real time)")
    p.add_argument("--fast", action="store_true", help="as fast as possible, no pacing")
    p.add_argument("--loop", action="store_true", help="loop the trace (stop with --samples or Ctrl-C)")
    p.add_argument("--samples", type=int, metavar="N", help="stop after N samples (>= 1)")

    p = sub.add_parser("devices", help="list recognised HID trackers and serial ports",
                       **_examples("vr-trace devices", "vr-trace devices --json"))
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return ap


def _main(args: list[str]) -> int:
    try:
        # --debug may come anywhere (run_command has already seen it)
        ns = _parser().parse_args([a for a in args if a != "--debug"])
    except SystemExit as exit_:
        return int(exit_.code or 0)
    _check_options(ns)
    return {"info": _info, "fuse": _fuse, "convert": _convert, "plot": _plot,
            "predict-error": _predict_error, "record": _record, "replay": _replay,
            "devices": _devices}[ns.cmd](ns)


def _check_options(ns: argparse.Namespace) -> None:
    """Refuse option values that cannot work, before anything is read or written."""
    if ns.cmd == "predict-error":
        from devices.predict import check_horizon_ms, check_time_constant_s  # scipy: load on demand

        check_horizon_ms(ns.horizon_ms, "--horizon-ms")
        check_time_constant_s(ns.smooth_ms, "--smooth-ms")
    if getattr(ns, "speed", None) is not None:
        check_speed(ns.speed, "--speed")
    if getattr(ns, "samples", None) is not None and ns.samples < 1:
        raise DeviceError("--samples", f"must be >= 1, got {ns.samples}")
    if getattr(ns, "duration", None) is not None and not (math.isfinite(ns.duration) and ns.duration > 0):
        raise DeviceError("--duration", f"must be > 0 s, got {ns.duration:g}")


def _refuse_overwriting_input(inp: str, out: str) -> None:
    """An output that is the input file (or a link to it) would destroy the input: refuse.
    An empty output name is refused here too (it would name the current directory)."""
    if not out:
        raise DeviceError("output", "empty file name")
    try:
        same = os.path.samefile(inp, out)
    except OSError:  # either does not exist (yet): nothing to overwrite
        same = False
    if same:
        raise DeviceError(out, f"is the input file ({inp}); choose another output")


def _note_unusual_suffix(out: str, suffixes: tuple[str, ...], written_as: str) -> None:
    """Say on stderr when OUT's extension will not tell a reader what the file holds."""
    if not out.lower().endswith(suffixes):
        print(f"note: {out}: written as {written_as} (a name ending in {' or '.join(suffixes)} would say so)",
              file=sys.stderr)


def _load(ns: argparse.Namespace, attr: str = "trace") -> Trace:
    trace = load_trace(getattr(ns, attr), format=ns.format, repair_time=ns.repair_time)
    if "repaired" in trace.meta:
        print(f"repaired: {trace.meta['repaired']}", file=sys.stderr)
    return trace


def _angular_speed_deg_s(trace: Trace) -> np.ndarray:
    if trace.kind == "imu":
        return np.degrees(np.linalg.norm(trace.gyro(), axis=1))
    from devices.predict import angular_velocity_from_poses
    from devices.readers import hemisphere_align

    return np.degrees(np.linalg.norm(angular_velocity_from_poses(trace.t_ns, hemisphere_align(trace.quaternions())), axis=1))


GAP_FACTOR = 3.0
GAP_RULE = f"a gap is a spacing longer than {GAP_FACTOR:g} x the median spacing"


def distinct_ms(a_s: float, b_s: float, least: int = 1, most: int = 6) -> tuple[str, str]:
    """a_s and b_s (seconds) as milliseconds with the fewest decimals (``least``..``most``) that
    tell them apart, so "longest 30.239 ms" never reads like "threshold 30.2 ms"."""
    for d in range(least, most + 1):
        a, b = f"{a_s * 1e3:.{d}f}", f"{b_s * 1e3:.{d}f}"
        if a != b:
            return a, b
    return a, b


def gaps_line(gaps: dict) -> str:
    """The text `vr-trace info` prints for its ``gaps`` figures."""
    if not gaps["count"]:
        return f"no gaps (none longer than {gaps['threshold_s'] * 1e3:.1f} ms = {GAP_FACTOR:g} x the median spacing)"
    longest, thr = distinct_ms(gaps["longest_s"], gaps["threshold_s"])
    return f"{gaps['count']} longer than {thr} ms ({GAP_FACTOR:g} x the median spacing), longest {longest} ms"


def trace_info(trace: Trace) -> dict:
    """The figures `vr-trace info` shows (see docs/traces.md for each key)."""
    t = trace.t_ns
    dt = np.diff(t) * 1e-9
    info: dict = {"path": trace.path, "format": trace.meta.get("format", ""), "kind": trace.kind,
                  "samples": int(len(trace)), "duration_s": round(trace.duration_s, 6)}
    if len(dt):
        rate = 1.0 / dt
        med = float(np.median(dt))
        p5, p95 = np.percentile(rate, [5, 95])
        thr = GAP_FACTOR * med
        gaps = dt[dt > thr]
        info["rate_hz"] = {"median": round(1.0 / med, 3), "spread": round(float(p95 - p5), 3),
                           "p5": round(float(p5), 3), "p95": round(float(p95), 3)}
        # to the ns, so that a gap just over the threshold never prints equal to it
        info["gaps"] = {"count": int(len(gaps)), "longest_s": round(float(gaps.max()) if len(gaps) else 0.0, 9),
                        "threshold_s": round(thr, 9), "rule": GAP_RULE}
    else:
        info["rate_hz"] = {"median": 0.0, "spread": 0.0, "p5": 0.0, "p95": 0.0}
        info["gaps"] = {"count": 0, "longest_s": 0.0, "threshold_s": 0.0, "rule": GAP_RULE}
    w = _angular_speed_deg_s(trace)
    info["angular_velocity_deg_s"] = {"peak": round(float(w.max()), 3), "p99": round(float(np.percentile(w, 99)), 3)}
    info["meta"] = trace.meta
    return info


def _info(ns: argparse.Namespace) -> int:
    info = trace_info(_load(ns))
    if ns.json:
        print(json.dumps(info))
        return 0
    r, g, w = info["rate_hz"], info["gaps"], info["angular_velocity_deg_s"]
    print(f"{info['path']}: {info['kind']} trace ({info['format']})")
    print(f"  samples      {info['samples']}")
    print(f"  duration     {info['duration_s']:.3f} s")
    print(f"  rate         {r['median']:.2f} Hz median, {r['p5']:.2f}..{r['p95']:.2f} Hz (p5..p95)")
    print(f"  gaps         {gaps_line(g)}")
    print(f"  angular vel. {w['peak']:.1f} deg/s peak, {w['p99']:.1f} deg/s p99")
    for k, v in info["meta"].items():
        print(f"  {k}: {v}")
    return 0


def _fuse(ns: argparse.Namespace) -> int:
    from devices.fusion import FusionSettings, fuse_trace

    _refuse_overwriting_input(ns.trace, ns.out)
    poses = fuse_trace(_load(ns), FusionSettings(use_mag=ns.mag))
    write_trace(poses, ns.out)
    _note_unusual_suffix(ns.out, (".csv", ".npz"), "m2p CSV")
    print(f"wrote {len(poses)} poses to {ns.out}", file=sys.stderr)
    return 0


def _convert(ns: argparse.Namespace) -> int:
    _refuse_overwriting_input(ns.input, ns.output)
    trace = _load(ns, "input")
    write_trace(trace, ns.output)
    _note_unusual_suffix(ns.output, (".csv", ".npz"), "m2p CSV")
    print(f"wrote {len(trace)} {trace.kind} samples to {ns.output}", file=sys.stderr)
    return 0


AXES_NOTE = "axes: m2p's (OpenXR head frame: +X right, +Y up, +Z back), converted at load, not the file's own"


def plot_panels(trace: Trace) -> tuple[list[tuple[str, np.ndarray, tuple[str, ...] | str]], str]:
    """What `vr-trace plot` draws: (panels of (y label, values (N, k), curve names), a note on
    the axes). Pose traces: yaw/pitch/roll in degrees (intrinsic Y-X-Z), yaw and roll unwrapped
    so a turn past ±180° is a continuous curve, not a vertical jump; angular speed deg/s."""
    if trace.kind == "imu":
        panels = [("gyro (deg/s)", np.degrees(trace.gyro()), "xyz"), ("accel (m/s²)", trace.accel(), "xyz")]
        if trace.has_mag:
            panels.append(("mag (µT)", trace.mag(), "xyz"))
        return panels, AXES_NOTE
    from scipy.spatial.transform import Rotation

    eul = Rotation.from_quat(trace.quaternions()).as_euler("YXZ")
    eul[:, 0] = np.unwrap(eul[:, 0])
    eul[:, 2] = np.unwrap(eul[:, 2])
    return ([("orientation (deg)", np.degrees(eul), ("yaw (unwrapped)", "pitch", "roll (unwrapped)")),
             ("angular speed (deg/s)", _angular_speed_deg_s(trace)[:, None], ("|ω|",))],
            "yaw: about +Y (up), pitch: about +X (right), roll: about +Z (back); " + AXES_NOTE)


def _plot(ns: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _refuse_overwriting_input(ns.trace, ns.out)
    trace = _load(ns)
    t = (trace.t_ns - trace.t_ns[0]) * 1e-9
    panels, note = plot_panels(trace)
    fig, axes = plt.subplots(len(panels), 1, sharex=True, figsize=(10, 2.6 * len(panels)), squeeze=False)
    for ax, (label, vals, names) in zip(axes[:, 0], panels):
        for j, name in enumerate(names):
            ax.plot(t, vals[:, j], lw=0.7, label=name)
        ax.set_ylabel(label)
        ax.legend(loc="upper right", fontsize="small")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    import textwrap

    fig.suptitle("\n".join([str(trace.path), *textwrap.wrap(note, 120)]), fontsize="small")
    fig.tight_layout()
    try:
        atomic_write(ns.out, lambda f: fig.savefig(f, format="png", dpi=100), binary=True)
    finally:
        plt.close(fig)
    _note_unusual_suffix(ns.out, (".png",), "PNG")
    print(f"wrote {ns.out}", file=sys.stderr)
    return 0


def _predict_error(ns: argparse.Namespace) -> int:
    from devices.predict import prediction_error

    res = prediction_error(_load(ns), ns.horizon_ms, ns.method, ns.smooth_ms / 1e3)
    if ns.json:
        print(json.dumps({"horizon_ms": res["horizon_ms"], "hold": res["hold"], "predicted": res["predicted"]}))
        return 0
    print(f"horizon {res['horizon_ms']:g} ms, {res['samples']} samples, method {res['method']}")
    print(f"{'':10}{'p50':>9}{'p95':>9}{'p99':>9}  (degrees)")
    for name in ("hold", "predicted"):
        r = res[name]
        print(f"{name:10}{r['p50']:9.3f}{r['p95']:9.3f}{r['p99']:9.3f}")
    return 0


def _record(ns: argparse.Namespace) -> int:
    from devices.recorder import TraceRecorder, record
    from devices.sources import open_source

    _refuse_overwriting_input(ns.source, ns.out)
    _refuse_overwriting_input(ns.source, str(TraceRecorder.partial_path(ns.out)))
    src = open_source(ns.source, speed=ns.speed, fast=ns.fast, loop=ns.loop, format=ns.format,
                      repair_time=ns.repair_time)
    if ns.loop and ns.duration is None and ns.samples is None:
        print("looping until Ctrl-C", file=sys.stderr)
    n = record(src, ns.out, duration_s=ns.duration, max_samples=ns.samples, meta={"source": ns.source},
               on_event=lambda ev: print(f"{ev.kind}: {ev.detail}", file=sys.stderr))
    _note_unusual_suffix(ns.out, (".csv", ".npz"), "m2p CSV")
    print(f"recorded {n} samples to {ns.out}", file=sys.stderr)
    return 0


def _replay(ns: argparse.Namespace) -> int:
    from devices.replay import ReplaySource
    from devices.trace_format import csv_preamble, format_row

    trace = _load(ns)
    source = ReplaySource(trace, speed=ns.speed, fast=ns.fast, loop=ns.loop)  # checks before any output
    cols = trace.columns()
    out = sys.stdout
    out.write(csv_preamble(trace.kind, cols, {"source": f"replay of {trace.path}"}))
    n = 0
    try:
        for s in source:
            row = np.zeros(1, dtype=trace.data.dtype)[0]
            if trace.kind == "imu":
                vals = (*s.gyro, *s.accel, *(s.mag or (np.nan,) * 3))
                names = ("gx", "gy", "gz", "ax", "ay", "az", "mx", "my", "mz")
            else:
                vals = (*s.orientation, *(s.position or (np.nan,) * 3))
                names = ("qx", "qy", "qz", "qw", "px", "py", "pz")
            row["t_ns"] = s.t_ns
            for k, v in zip(names, vals):
                row[k] = v
            out.write(format_row(trace.kind, cols, row) + "\n")
            out.flush()
            n += 1
            if ns.samples is not None and n >= ns.samples:
                break
    except KeyboardInterrupt:
        pass
    return 0


def _devices(ns: argparse.Namespace) -> int:
    hid: list[dict] = []
    hid_note = ""
    try:
        from devices import rift

        hid = list(rift.enumerate_trackers())
    except ImportError as err:
        hid_note = f"HID driver unavailable ({err})"
    except DeviceError as err:
        hid_note = err.line()
    ports = []
    try:
        from serial.tools import list_ports

        ports = [{"device": p.device, "description": p.description, "hwid": p.hwid} for p in list_ports.comports()]
    except ImportError as err:  # pragma: no cover - pyserial is a dependency
        hid_note += f"; serial ports unavailable ({err})"
    if ns.json:
        print(json.dumps({"hid": hid, "serial": ports, **({"note": hid_note} if hid_note else {})}, default=str))
        return 0
    print("HID trackers:" + ("" if hid else " none found" + (f" ({hid_note})" if hid_note else "")))
    for d in hid:
        print("  " + "  ".join(f"{k}={v}" for k, v in d.items()))
    print("serial ports:" + ("" if ports else " none found"))
    for p in ports:
        print(f"  {p['device']}  {p['description']}")
    return 0
