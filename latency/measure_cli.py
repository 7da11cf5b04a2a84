"""``vr-latency measure-rig`` and ``vr-latency measure-video``: latency measured from outside the
system (a photodiode + IMU rig, a high-speed camera), each printed beside the model's figure
for the same pipeline and headset (:mod:`latency.measure_model`). Hooked into :mod:`latency.cli`
by :func:`add_parsers` and :func:`run`; the analysis is :mod:`latency.onsets`.
"""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from latency.errors import LatencyError
from latency.onsets import Alignment, stats_ms

__all__ = ["DEFAULT_PIPELINE", "add_parsers", "rig_json", "run", "video_json"]

DEFAULT_PIPELINE = "warpd"
"""The model measurements are printed beside by default: m2p's own daemon (configs/pipelines/warpd.toml)."""


def _model_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--pipeline", default=DEFAULT_PIPELINE, metavar="NAME|FILE",
                   help=f"the model to print beside the measurement (default {DEFAULT_PIPELINE}: m2p's daemon)")
    p.add_argument("--line", default="middle", choices=("first", "middle", "last"),
                   help="where the sensor sits along the scan, for the model (default middle)")
    p.add_argument("--threshold", type=float, metavar="X",
                   help="onset threshold in the motion's unit, the same on both signals "
                        "(default: a tenth of the median movement)")
    p.add_argument("--json", action="store_true", help="print JSON (figures in ms)")
    p.add_argument("--plot", metavar="FILE.png", help="both signals, aligned, each onset marked")


def _epilog(examples: str) -> str:
    return (f"examples:\n{textwrap.indent(textwrap.dedent(examples).strip(), '  ')}\n\n"
            "--pipeline, --headset and --set as in vr-latency budget (its --help lists the\n"
            "names; keys: docs/config.md). The method and the rig: docs/measure.md.")


def add_parsers(sub, formatter: type, common: Callable[..., None], epilog: Callable[[str], str] | None = None) -> None:
    """Add ``measure-rig`` and ``measure-video`` to ``sub`` (the ``vr-latency`` subparsers);
    ``epilog`` is not used (these commands' own is shorter than 80 columns a line)."""
    epilog = _epilog
    r = sub.add_parser(
        "measure-rig", help="latency from a photodiode + IMU rig (serial or a recording)", formatter_class=formatter,
        description=textwrap.fill(
            "The rig streams micros,gx,gy,gz,brightness lines (docs/measure.md). The gyro's angle and "
            "the displayed angle read from the photodiode (warpd serve --pattern rig) are calibrated "
            "against each other; each movement's onset is found on both with one threshold, and the "
            "lag that aligns them over the whole recording is the cross-correlation latency.", width=78),
        epilog=epilog("""
            vr-latency measure-rig serial:/dev/ttyACM0 --seconds 60 --record rig.csv
            vr-latency measure-rig rig.csv --axis y --json
            vr-latency measure-rig rig.csv --plot rig.png --headset dk2
        """))
    r.add_argument("source", metavar="SOURCE", help="serial:URL (a device or pyserial URL) or a recorded file")
    r.add_argument("--record", metavar="FILE", help="keep every line read from the serial port in FILE")
    r.add_argument("--seconds", type=float, default=60.0, metavar="S",
                   help="serial: record this long on the rig's clock (default 60; Ctrl-C stops early)")
    r.add_argument("--baud", type=int, default=1_000_000, metavar="N", help="serial: baud rate (default 1000000)")
    r.add_argument("--timeout", type=float, default=2.0, metavar="S",
                   help="serial: a rig silent this long has stopped: an error (default 2)")
    r.add_argument("--axis", choices=("x", "y", "z"), help="gyro axis (default: the one with most motion)")
    _model_args(r)
    common(r, frames=False)
    v = sub.add_parser(
        "measure-video", help="latency from a high-speed video of a moving marker and the display",
        formatter_class=formatter,
        description=textwrap.fill(
            "In each region, the bright marker's position (the centroid of pixels above --level) or, "
            "with --display-kind brightness, the display region's mean brightness. The display is "
            "calibrated against the motion; onsets use one threshold on both, and the lag that aligns "
            "them over the whole video is the cross-correlation latency; one camera frame is the "
            "resolution.", width=78),
        epilog=epilog("""
            vr-latency measure-video a.mp4 --motion 40,300,400,80 --display 900,200,30,30
            vr-latency measure-video a.mp4 --motion 0,0,320,60 --display 0,60,320,9 --json
            vr-latency measure-video a.mp4 --motion 0,0,99,9 --display 0,9,99,9 --axis x
            vr-latency measure-video a.mov --motion 0,0,99,9 --display 0,9,99,9 \\
                --display-kind brightness --readout-ms 4 --plot video.png
        """))
    v.add_argument("video", metavar="VIDEO", help="the camera's file (anything PyAV/FFmpeg decodes)")
    v.add_argument("--motion", required=True, metavar="X,Y,W,H", help="region of the moving marker, pixels")
    v.add_argument("--display", required=True, metavar="X,Y,W,H", help="region of the display, pixels")
    v.add_argument("--axis", choices=("x", "y"), help="marker position along x or y (default: more motion)")
    v.add_argument("--display-kind", default="marker", choices=("marker", "brightness"),
                   help="read the display as a marker (default) or as its mean brightness")
    v.add_argument("--level", type=int, default=128, metavar="Y",
                   help="luma (0-255) above which a pixel is a marker's (default 128)")
    v.add_argument("--readout-ms", type=float, default=0.0, metavar="MS",
                   help="rolling shutter: top row to bottom row (default 0: global shutter)")
    _model_args(v)
    common(v, frames=False)


def _model(args: argparse.Namespace, camera_fps: float | None):
    from latency.measure_model import measured_latency

    return measured_latency(args.pipeline, args.line, camera_fps, headset=args.headset, sets=args.sets, seed=args.seed)


def _summary(a: Alignment) -> dict:
    return {"events": a.events, "onset_latency_ms": stats_ms(a.latencies_ns),
            "xcorr_latency_ms": round(a.xcorr_lag_ns / 1e6, 3)}


def _model_json(model) -> dict:
    return {"pipeline": model.pipeline, "headset": model.headset, "line": model.line,
            "measured_latency_ms": model.measured_latency_ms, "view_latency_ms": model.view_latency_ms}


def rig_json(a: Alignment, samples: int, rate_hz: float, model=None) -> dict:
    """``measure-rig --json``: events, onset_latency_ms, xcorr_latency_ms, samples, rate_hz (and
    the model's figure, ``model``, with the difference of the means, ``model_difference_ms``)."""
    out = _summary(a) | {"samples": samples, "rate_hz": round(rate_hz, 3)}
    return out | _with_model(out, model)


def video_json(a: Alignment, fps: float, frames: int, model=None) -> dict:
    """``measure-video --json``: fps, frames, events, onset_latency_ms, xcorr_latency_ms,
    camera_frame_ms (and ``model``, ``model_difference_ms``)."""
    out = {"fps": round(fps, 3), "frames": frames} | _summary(a) | {"camera_frame_ms": round(1e3 / fps, 3)}
    return out | _with_model(out, model)


def _with_model(out: dict, model) -> dict:
    if model is None:
        return {}
    mean = out["onset_latency_ms"]["mean"]
    return {"model": _model_json(model),
            "model_difference_ms": None if mean is None else round(mean - model.measured_latency_ms["mean"], 3)}


def _f(x: float | None) -> str:
    return "-" if x is None else f"{x:7.2f}"


def _text(head: list[str], a: Alignment, unit: str, model, resolution: str) -> str:
    s = stats_ms(a.latencies_ns)
    m = model.measured_latency_ms
    lines = head + [
        f"  onsets: {a.events}, threshold {a.threshold:.3g} {unit} on both signals; {resolution}",
        f"  {'ms':<34}{'p50':>7} {'mean':>7} {'std':>7} {'min':>7} {'max':>7}",
        f"  {'measured onset latency':<34}" + " ".join(_f(s[k]) for k in ("p50", "mean", "std", "min", "max")),
        f"  {('model: ' + model.pipeline + ', ' + model.line + ' line')[:34]:<34}"
        + " ".join(_f(m[k]) for k in ("p50", "mean", "std", "min", "max")),
        f"  {'measured - model (mean)':<34}{'':>8}{_f(s['mean'] - m['mean'])}",
        f"  cross-correlation latency {a.xcorr_lag_ns / 1e6:.2f} ms (the lag over the whole recording)",
    ]
    return "\n".join(lines) + "\n"


def _rig(args: argparse.Namespace, progress_cls) -> int:
    from latency import rig

    if args.seconds <= 0 or args.timeout <= 0 or args.baud <= 0:
        raise LatencyError("--seconds/--timeout/--baud", "must be positive")
    src = args.source
    if src.startswith("serial:"):
        url = src[len("serial:"):]
        if not url:
            raise LatencyError("SOURCE", "name a port after serial: (e.g. serial:/dev/ttyACM0)")
        recorder = rig.Recorder(args.record)
        bar = progress_cls(1, label="recording")
        try:
            rec = rig.read_serial(url, args.seconds, recorder, baudrate=args.baud, timeout_s=args.timeout,
                                  progress=bar.update)
        finally:
            bar.close()
        if args.record:
            print(f"wrote {rec.samples} samples to {args.record}", file=sys.stderr)
    else:
        if args.record:
            raise LatencyError("--record", "only for a serial: source (a file is already a recording)")
        rec = rig.read_file(src)
    a, axis = rig.measure(rec, args.axis, args.threshold, where=src)
    model = _model(args, None)
    if args.plot:
        from latency.measure_plot import write_measure_plot
        write_measure_plot(a, args.plot, f"measure-rig {src}: gyro angle about {axis} and the displayed angle", "deg")
        print(f"wrote the plot to {args.plot}", file=sys.stderr)
    if args.json:
        sys.stdout.write(json.dumps(rig_json(a, rec.samples, rec.rate_hz, model), indent=2) + "\n")
        return 0
    span = (rec.t_ns[-1] - rec.t_ns[0]) * 1e-9
    head = [f"measure-rig {src if src.startswith('serial:') else Path(src).name}",
            f"  {rec.samples:,} samples over {span:.1f} s at {rec.rate_hz:.1f} Hz, gyro axis {axis}; "
            f"{abs(a.gain):.3g} counts/deg"]
    sys.stdout.write(_text(head, a, "deg", model, f"one sample is {1e3 / rec.rate_hz:.2f} ms"))
    return 0


def _video(args: argparse.Namespace, progress_cls) -> int:
    from latency.onsets import align
    from latency.video import parse_region, read_video

    if not 0 <= args.level <= 255:
        raise LatencyError("--level", f"must be 0 to 255, got {args.level}")
    if not 0 <= args.readout_ms <= 1000:
        raise LatencyError("--readout-ms", f"must be 0 to 1000 ms, got {args.readout_ms}")
    motion, display = parse_region(args.motion, "--motion"), parse_region(args.display, "--display")
    bar = progress_cls(1, label="decoding")
    try:
        sig = read_video(args.video, motion, display, axis=args.axis, display_kind=args.display_kind,
                         level=args.level, readout_ns=int(round(args.readout_ms * 1e6)), progress=bar.update)
    finally:
        bar.close()
    try:
        a = align(sig.t_ns, sig.motion, sig.display, args.threshold)
    except LatencyError as err:
        raise LatencyError(args.video, err.what) from None
    # the rolling shutter read the display's rows this much later than the marker's
    shift = sig.display_offset_ns - sig.motion_offset_ns
    if shift:
        a = replace(a, xcorr_lag_ns=a.xcorr_lag_ns + shift, display_onsets_ns=a.display_onsets_ns + shift)
    model = _model(args, sig.fps)
    if args.plot:
        from latency.measure_plot import write_measure_plot
        write_measure_plot(a, args.plot, f"measure-video {args.video}: marker along {sig.motion_axis} and the display",
                           "px")
        print(f"wrote the plot to {args.plot}", file=sys.stderr)
    if args.json:
        sys.stdout.write(json.dumps(video_json(a, sig.fps, sig.frames, model), indent=2) + "\n")
        return 0
    kind = "brightness" if sig.display_axis is None else f"along {sig.display_axis}"
    head = [f"measure-video {Path(args.video).name}",
            f"  {sig.frames:,} frames at {sig.fps:.3f} fps, {sig.size[0]}x{sig.size[1]}; marker along "
            f"{sig.motion_axis}, display {kind}"]
    sys.stdout.write(_text(head, a, "px", model, f"one camera frame is {1e3 / sig.fps:.2f} ms"))
    return 0


class _NoProgress:
    """No bar where stderr is not a terminal (a log, a pipe): the error line stays the only line."""

    def __init__(self, *_a, **_k) -> None:
        pass

    def update(self, fraction: float) -> None:
        pass

    def close(self) -> None:
        pass


def run(args: argparse.Namespace, progress_cls) -> int:
    """Run ``measure-rig`` or ``measure-video`` (``progress_cls``: the bar, shown on a terminal only)."""
    if not sys.stderr.isatty():
        progress_cls = _NoProgress
    return {"measure-rig": _rig, "measure-video": _video}[args.command](args, progress_cls)
