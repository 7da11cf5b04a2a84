"""``warpd``: the compositor's command line (one-shot offline warps and the benchmark)."""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import textwrap
from collections.abc import Sequence

import moderngl

from devices.errors import CommandLineParser, run_command
from devices.pose import Pose, angle_between_deg
from warp.errors import WarpError
from warp.eye import SCAN_DIRECTIONS, DisplaySpec, EyeBuffer, Fov, check_depth_range

__all__ = ["main", "build_parser", "parse_fov", "parse_pose", "parse_size", "parse_depth_range", "MAX_POSITION_M", "MAX_SIZE_PX"]

MAX_POSITION_M = 1000.0
"""The largest position component a pose option takes, metres: far beyond any tracking space,
yet small enough for float32 on the GPU (0.06 mm steps at 1 km)."""

MAX_SIZE_PX = 65536
"""The largest side a size option parses, pixels; the GL context's own limit is checked next."""

CONVENTIONS = textwrap.fill(
    "Conventions: angles in degrees; field of view as L,R,U,D tangent angles (left and down negative: write "
    "--fov=-50,50,40,-40); poses are world-from-eye in OpenXR axes (+X right, +Y up, -Z forward), "
    "QX,QY,QZ,QW[,PX,PY,PZ] with the quaternion scalar last and of unit length within 1% (OpenXR's rule), "
    "positions in metres (within +-1000); images have row 0 at the top.", width=79, break_on_hyphens=False)

DESCRIPTION = textwrap.fill(
    "warpd: the m2p late-warp compositor, headless (OpenGL 3.3 through EGL; Mesa llvmpipe without a GPU).",
    width=79) + "\n\n" + textwrap.fill(
    "It re-projects a rendered frame to newer head poses: rotation-only reverse time warp interpolated per "
    "scanline, or a depth-aware positional warp (forward grid or reverse search); as a daemon (serve) it keeps "
    "a virtual display's vsync and warps its clients' newest frames before each scanout.", width=79) + "\n\n" + CONVENTIONS

ERRORS = """\
errors are one line 'error: <where>: <what>' with exit status 2 (--debug shows
the traceback)."""

WARP_EXAMPLES = """\
  # a frame to try it on: the built-in test scene, colour and linear depth:
  warpd scene --out frame.png --depth-out depth.npy --fov=-45,45,45,-45
  # turn the head 10 degrees to the left (about +Y) after rendering:
  warpd warp --color frame.png --fov=-45,45,45,-45 --render-pose 0,0,0,1 \\
             --display-pose 0,0.0871557,0,0.9961947 --out warped.png
  # per-scanline: the top row sees the first pose, the bottom row the end pose:
  warpd warp --color frame.png --fov=-45,45,45,-45 --render-pose 0,0,0,1 \\
             --display-pose 0,0,0,1 --display-pose-end 0,0.0436194,0,0.9990482 \\
             --scan top-to-bottom --out w.png --json
  # positional warp with a depth map (float32 .npy, linear metres), the eye
  # moved 5 cm right:
  warpd warp --color frame.png --depth depth.npy --fov=-45,45,45,-45 \\
             --render-pose 0,0,0,1 --display-pose 0,0,0,1,0.05,0,0 \\
             --mode reverse-depth --out w.png
  # the same with the renderer's GL depth buffer (window depth 0..1, near
  # 0.05 m, far 100 m):
  warpd warp --color frame.png --depth zbuffer.npy --depth-range 0.05,100 \\
             --fov=-45,45,45,-45 --render-pose 0,0,0,1 \\
             --display-pose 0,0,0,1,0.05,0,0 --mode reverse-depth --out w.png
"""

EPILOG = """\
examples:
""" + WARP_EXAMPLES + """\
  warpd bench --quick
  # the daemon, a client that stalls now and then, and its live statistics
  # (docs/warpd.md):
  warpd serve --set display.width_px=120 --set display.height_px=135 \\
              --stats-out run.json &
  warpd demo-client --stall-every 100 --stall-ms 50 --frames 600
  warpd stats

""" + ERRORS


_NEEDS_VALUE = ("--pose", "--fov", "--display-fov", "--render-pose", "--display-pose", "--display-pose-end")
_NUMBER_LIST = re.compile(r"^-[\d.]")


def _join_negative_values(args: list[str]) -> list[str]:
    """Let ``--fov -50,50,40,-40`` work as well as ``--fov=-50,50,40,-40`` (argparse would read
    the value as an option)."""
    out, i = [], 0
    while i < len(args):
        a = args[i]
        if a in _NEEDS_VALUE and i + 1 < len(args) and _NUMBER_LIST.match(args[i + 1]):
            out.append(f"{a}={args[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def _floats(text: str, name: str, counts: tuple[int, ...]) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise WarpError(name, f"expected {' or '.join(map(str, counts))} comma-separated numbers, got {text!r}") from None
    if len(values) not in counts or not all(math.isfinite(v) for v in values):
        raise WarpError(name, f"expected {' or '.join(map(str, counts))} finite comma-separated numbers, got {text!r}")
    return values


def parse_fov(text: str, name: str = "--fov") -> Fov:
    """'L,R,U,D' in degrees (left and down negative) → Fov."""
    l, r, u, d = _floats(text, name, (4,))
    try:
        return Fov.from_degrees(l, r, u, d)
    except WarpError as err:
        raise WarpError(name, err.what) from None


QUATERNION_NORM_TOLERANCE = 0.01
"""A pose option's quaternion must have unit length within 1 % (``| |q| - 1 | <= 0.01``), the
rule OpenXR gives for ``XrPosef`` (a runtime returns XR_ERROR_POSE_INVALID beyond it); within
it, the quaternion is normalised."""


def parse_pose(text: str, name: str) -> Pose:
    """'QX,QY,QZ,QW[,PX,PY,PZ]' → Pose: a unit quaternion within
    :data:`QUATERNION_NORM_TOLERANCE` (then normalised), position components in metres, at most
    :data:`MAX_POSITION_M` in magnitude. WarpError naming the option otherwise."""
    v = _floats(text, name, (4, 7))
    norm = math.hypot(*v[:4])   # scaled internally: no overflow short of a norm above 1.8e308
    if not abs(norm - 1.0) <= QUATERNION_NORM_TOLERANCE:
        raise WarpError(name, f"the quaternion must have unit length within {QUATERNION_NORM_TOLERANCE:.0%} "
                        f"(as OpenXR requires of a pose: XR_ERROR_POSE_INVALID), got norm {norm:.6g} in {text!r}")
    if any(abs(p) > MAX_POSITION_M for p in v[4:]):
        raise WarpError(name, f"position components must be within +-{MAX_POSITION_M:g} m, got {text!r}")
    try:
        return Pose(tuple(v[:4]), tuple(v[4:]) if len(v) == 7 else (0.0, 0.0, 0.0))
    except ValueError as err:
        raise WarpError(name, str(err)) from None


def parse_depth_range(text: str, name: str = "--depth-range") -> tuple[float, float]:
    """'NEAR,FAR' in metres (0 < near < far) → (near, far)."""
    near, far = _floats(text, name, (2,))
    return check_depth_range(near, far, name)


def parse_size(text: str, name: str = "--display-size") -> tuple[int, int]:
    """'WxH' → (width, height) positive integers, each at most :data:`MAX_SIZE_PX` (the GL
    context's limits are checked when it exists: :func:`warp.gl_limits.check_image_size`)."""
    m = re.fullmatch(r"\s*(\d{1,9})\s*[xX]\s*(\d{1,9})\s*", text)
    if not m or int(m[1]) <= 0 or int(m[2]) <= 0 or int(m[1]) > MAX_SIZE_PX or int(m[2]) > MAX_SIZE_PX:
        raise WarpError(name, f"expected WIDTHxHEIGHT in pixels (1..{MAX_SIZE_PX}), got {text!r}")
    return int(m[1]), int(m[2])


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.RawDescriptionHelpFormatter
    p = CommandLineParser(prog="warpd", description=DESCRIPTION, epilog=EPILOG, formatter_class=fmt)
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True, parser_class=CommandLineParser)

    w = sub.add_parser("warp", help="re-project one captured frame to new display poses (offline)", description="Re-project one frame: read a colour PNG (and a depth .npy), warp it from\n--render-pose to --display-pose (and --display-pose-end for the last scanline),\nwrite a PNG.\n\n" + CONVENTIONS, epilog="examples:\n" + WARP_EXAMPLES + "\n" + ERRORS, formatter_class=fmt)
    w.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)
    g = w.add_argument_group("input frame")
    g.add_argument("--color", required=True, metavar="IN.png", help="rendered colour, sRGB (PNG or any image Pillow reads)")
    g.add_argument("--depth", metavar="IN.npy", help="float32 (H, W) linear depth in metres along -Z; required by the depth modes")
    g.add_argument("--depth-range", metavar="NEAR,FAR", help="--depth holds a GL depth buffer instead: window depth in [0, 1] of a perspective projection with these near and far planes (metres)")
    g.add_argument("--fov", required=True, metavar="L,R,U,D", help="the frame's field of view, degrees, e.g. --fov=-50,50,40,-40")
    g.add_argument("--render-pose", required=True, metavar="QX,QY,QZ,QW[,PX,PY,PZ]", help="pose the frame was rendered at (world from eye)")
    g = w.add_argument_group("display")
    g.add_argument("--display-fov", metavar="L,R,U,D", help="the display's field of view (default: the frame's; narrower = overscan)")
    g.add_argument("--display-size", metavar="WxH", help="output size in pixels (default: the input's)")
    g.add_argument("--display-pose", required=True, metavar="QX,QY,QZ,QW[,PX,PY,PZ]", help="display pose; with --display-pose-end, the first scanline's")
    g.add_argument("--display-pose-end", metavar="QX,QY,QZ,QW[,PX,PY,PZ]", help="the last scanline's pose; scanlines in between are interpolated")
    g.add_argument("--scan", choices=SCAN_DIRECTIONS, default="top-to-bottom", metavar="DIRECTION",
                   help=f"scan direction: {', '.join(SCAN_DIRECTIONS)} (default top-to-bottom)")
    g = w.add_argument_group("warp")
    g.add_argument("--mode", choices=("rotation", "forward-depth", "reverse-depth"), default="rotation", help="rotation: orientation only (default); forward-depth: triangle grid; reverse-depth: per-pixel search")
    g.add_argument("--edge", choices=("black", "clamp"), default="black", help="pixels with no source: black (default) or clamp to the edge")
    g.add_argument("--interp", choices=("lerp", "slerp"), default="lerp", help="rotation mode, per-scanline interpolation: lerp of the two warp matrices (default, the article's; within 0.03 deg of slerp at 300 deg/s) or exact per-row slerp")
    g.add_argument("--blur-samples", type=int, default=1, metavar="N", help="rotation mode: motion-blur samples along the warp (default 1 = none)")
    g = w.add_argument_group("output")
    g.add_argument("--out", required=True, metavar="OUT.png", help="where to write the warped image (atomically)")
    g.add_argument("--json", action="store_true", help="print what was done as one JSON object on stdout")

    sc = sub.add_parser("scene", help="render the built-in test scene to a colour PNG and a depth .npy (a frame to warp)", description="Render m2p's test scene (a checkered room with objects at several depths)\nat a pose: the colour as an sRGB PNG and, with --depth-out, linear depth in\nmetres as float32 .npy. The result is a ready input for 'warpd warp', and the\nground truth the warp tests compare with.\n\n" + CONVENTIONS, epilog="example:\n  warpd scene --out frame.png --depth-out depth.npy --fov=-45,45,45,-45 \\\n              --size 640x640\n", formatter_class=fmt)
    sc.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)
    sc.add_argument("--pose", default="0,0,0,1", metavar="QX,QY,QZ,QW[,PX,PY,PZ]", help="eye pose, world from eye (default: identity, at the room's eye height)")
    sc.add_argument("--fov", default="-45,45,45,-45", metavar="L,R,U,D", help="field of view, degrees (default -45,45,45,-45)")
    sc.add_argument("--size", default="640x640", metavar="WxH", help="image size in pixels (default 640x640)")
    sc.add_argument("--out", required=True, metavar="OUT.png", help="colour image to write (atomically)")
    sc.add_argument("--depth-out", metavar="OUT.npy", help="also write the linear depth map (metres along -Z)")

    b = sub.add_parser("bench", help="time the warps against a plain textured copy on this GL context", description="Time each warp against a plain textured copy of the same size on one GL\ncontext; prints ratios (and milliseconds).",
                       epilog="examples:\n  warpd bench --quick                  # a smoke test in seconds\n"
                              "  warpd bench --size 540x600 --repeats 20 --json\n", formatter_class=fmt)
    b.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)
    b.add_argument("--quick", action="store_true", help="small frame and few repeats: a smoke test in seconds (fixed costs dominate there, so the ratios say little)")
    b.add_argument("--size", default=None, metavar="WxH", help="per-eye size (default 1080x1200; --quick: 270x300)")
    b.add_argument("--repeats", type=int, default=None, metavar="N", help="timed repeats per case (median is reported)")
    b.add_argument("--json", action="store_true", help="print the results as JSON")
    _add_daemon_parsers(sub, fmt)
    return p


SERVE_EPILOG = """\
examples:
  # a DK2 at a size this machine's CPU renderer keeps up with, a synthetic
  # head, 600 refreshes:
  warpd serve --headset dk2 --set display.width_px=240 \\
              --set display.height_px=270 --frames 600 --stats-out s.json
  # in another shell: an application that stalls 50 ms every 100 frames (the
  # display keeps going):
  warpd demo-client --stall-every 100 --stall-ms 50 --frames 1000
  warpd stats
  # race the beam in 8 bands, record what the user saw:
  warpd serve --continuous 8 --sink video:seen.mp4 --frames 300
  # the photodiode rig's pattern, a synthetic head turning 20 deg every 0.77 s:
  warpd serve --pattern rig --tracker moves:amp_deg=20,every_s=0.77
  # measure with an Oculus Latency Tester held on the patch (docs/measure.md):
  warpd serve --latency-tester hid --frames 900 --stats-out s.json

SIGINT/SIGTERM stop it cleanly (socket, shared memory and sinks closed, stats
written).
""" + ERRORS


def _add_daemon_parsers(sub, fmt) -> None:
    s = sub.add_parser("serve", help="run the compositor daemon: a virtual display fed by client applications",
                       description="Run the warp compositor daemon: keep a virtual display's vsync on the\n"
                                   "monotonic clock, take frames from client applications (warp.client,\n"
                                   "docs/warpd-protocol.md), and warp the newest to the newest head pose just\n"
                                   "before each scanout, re-warping the last one when a client is late.",
                       epilog=SERVE_EPILOG, formatter_class=fmt)
    s.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)
    s.add_argument("--headset", default=None, metavar="NAME|FILE", help="headset config (default dk2): its panel, refresh and scanout timing")
    s.add_argument("--set", action="append", default=[], metavar="key=value", help="override a headset key, e.g. --set display.width_px=540 (repeatable)")
    s.add_argument("--config", metavar="FILE", help="a TOML file with a [serve] table of these options (the command line wins)")
    s.add_argument("--socket", metavar="PATH", help="Unix socket (default $XDG_RUNTIME_DIR/m2p/warpd.sock)")
    s.add_argument("--tracker", default=None, metavar="SPEC", help="dk1 | dk2 | serial:URL?framing=... | replay:TRACE | synthetic[:yaw_deg=20,hz=0.5,rate_hz=1000] (default synthetic)")
    s.add_argument("--mode", choices=("rotation", "forward-depth", "reverse-depth"), default=None, help="warp: rotation (default) or a depth-aware one (clients must send depth)")
    s.add_argument("--continuous", type=int, default=None, metavar="BANDS", help="race the beam: BANDS band warps a refresh, the panel's scanlines split in BANDS "
                   "(the model's warp.bands; even on a panel scanning one eye after the other: half "
                   "per eye), each just before scanout reaches it, e.g. --continuous 8")
    s.add_argument("--predict", choices=("velocity", "none"), default=None, help="pose prediction to each scanline's photon time: velocity (default) or none (newest pose held)")
    s.add_argument("--sink", default=None, metavar="SPEC", help="null (default) | png:DIR | video:FILE.mp4 | shm:NAME: where the displayed images go")
    s.add_argument("--pattern", choices=("rig",), default=None,
                   help="show a test pattern until a client sends a frame: rig, a world-fixed gradient for "
                        "a photodiode rig (vr-latency measure-rig)")
    s.add_argument("--metrics", default=None, metavar="HOST:PORT", help="serve /metrics (Prometheus) and a live frame-timing page at http://HOST:PORT/ (default off; HOST 127.0.0.1)")
    s.add_argument("--frames", type=int, default=None, metavar="N", help="stop after N refreshes and write the stats")
    s.add_argument("--stats-out", default=None, metavar="FILE.json", help="write the summary here and the per-refresh records to FILE.csv beside it")
    s.add_argument("--realtime", action="store_true", help="run the refresh loop under SCHED_FIFO when permitted (root or CAP_SYS_NICE): "
                   "wake-up jitter p99 ~0.2 ms instead of ~1-2 ms on a loaded machine; its children do not inherit it")
    ns = s.add_argument_group("a streamed source (docs/streaming.md)")
    ns.add_argument("--source", default=None, metavar="tcp://HOST:PORT",
                    help="take frames from a warpd stream-server, e.g. --source tcp://127.0.0.1:9400")
    ns.add_argument("--key", default=None, metavar="FILE", help="the shared key (mode 0600), e.g. --key ~/.m2p/stream.key")
    ns.add_argument("--net-delay-ms", type=float, default=None, metavar="MS",
                    help="emulate a link: delay each way, ms, e.g. --net-delay-ms 20")
    ns.add_argument("--net-jitter-ms", type=float, default=None, metavar="MS",
                    help="emulated jitter each way, uniform +-MS, e.g. --net-jitter-ms 2")
    ns.add_argument("--loss", type=float, default=None, metavar="P",
                    help="emulated loss of each pose and frame, 0..1, e.g. --loss 0.01")
    lt = s.add_argument_group("latency tester (docs/measure.md)")
    lt.add_argument("--latency-tester", default=None, metavar="hid[:PATH]",
                    help="run LibOVR's test with an Oculus Latency Tester, e.g. --latency-tester hid")
    lt.add_argument("--tester-at", default=None, choices=("first", "middle", "last"),
                    help="scan position of the tester's patch (default middle), e.g. --tester-at first")
    lt.add_argument("--pipeline", default=None, metavar="NAME|FILE",
                    help="the model to compare with (default warpd), e.g. --pipeline warpd")
    lt.add_argument("--seed", type=int, default=None, metavar="N",
                    help="seed of the test's random settle times (default 1), e.g. --seed 7")

    d = sub.add_parser("demo-client", help="an application stand-in: renders the test scene at the predicted display pose",
                       description="Connect to 'warpd serve' and render warp/scene.py for each frame at the\n"
                                   "display pose the daemon predicts, optionally stalling, so you can watch\n"
                                   "time warp keep the display alive.",
                       epilog="examples:\n  warpd demo-client --render-ms 4 --stall-every 100 --stall-ms 50 --frames 600\n"
                              "  # frames that cost 4 ms of time and no CPU, a summary of their timing as JSON:\n"
                              "  warpd demo-client --scene none --render-ms 4 --frames 600 --json\n", formatter_class=fmt)
    d.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)
    d.add_argument("--socket", metavar="PATH", help="the daemon's socket (default $XDG_RUNTIME_DIR/m2p/warpd.sock)")
    d.add_argument("--render-ms", type=float, default=0.0, metavar="MS", help="extra time each frame takes, ms (on top of the real rendering)")
    d.add_argument("--stall-every", type=int, default=0, metavar="N", help="stall every N-th frame (0: never)")
    d.add_argument("--stall-ms", type=float, default=0.0, metavar="MS", help="how long a stall lasts, ms")
    d.add_argument("--frames", type=int, default=None, metavar="N", help="end after N frames (default: until the daemon stops)")
    d.add_argument("--threads", type=int, default=None, metavar="N",
                   help="llvmpipe rasteriser threads (LP_NUM_THREADS; default 1, or LP_NUM_THREADS "
                        "if set), e.g. --threads 2")
    d.add_argument("--scene", choices=("test", "none"), default="test",
                   help="test: render warp/scene.py (default); none: a cleared image, no GL, "
                        "e.g. --scene none --render-ms 4")
    d.add_argument("--json", action="store_true",
                   help="print a summary of the frames as JSON on stdout at the end: "
                        "wake_to_display_ms, work_ms, e.g. --frames 600 --json")

    ss = sub.add_parser("stream-server", help="render, encode and stream frames at the poses a daemon sends up",
                        description="Render the test scene (warp/scene.py) at each head pose a\n"
                                    "'warpd serve --source' sends, encode it with H.264 (warp/codec.py) and\n"
                                    "send it back with its render pose and timestamps. Both ends prove\n"
                                    "they hold the key; it listens on loopback unless told otherwise.",
                        epilog="examples:\n  warpd stream-key ~/.m2p/stream.key\n"
                               "  warpd stream-server --listen 127.0.0.1:9400 --key ~/.m2p/stream.key \\\n"
                               "      --set display.width_px=120 --set display.height_px=136\n"
                               "  warpd serve --source tcp://127.0.0.1:9400 --key ~/.m2p/stream.key \\\n"
                               "      --set display.width_px=120 --set display.height_px=136 --net-delay-ms 20\n",
                        formatter_class=fmt)
    ss.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)
    ss.add_argument("--listen", default="127.0.0.1:9400", metavar="HOST:PORT",
                    help="address to listen on (default 127.0.0.1:9400; port 0: any), e.g. --listen :0")
    ss.add_argument("--key", required=True, metavar="FILE", help="the shared key (mode 0600), e.g. --key stream.key")
    ss.add_argument("--bitrate", type=float, default=30.0, metavar="MBPS", help="H.264 bitrate, Mbit/s (default 30), e.g. --bitrate 50")
    ss.add_argument("--slices", type=int, default=1, metavar="N", help="x264 slices a frame (default 1), e.g. --slices 4")
    ss.add_argument("--headset", default=None, metavar="NAME|FILE", help="the panel rendered for (default dk2), e.g. --headset cv1")
    ss.add_argument("--set", action="append", default=[], metavar="key=value",
                    help="override a headset key, e.g. --set display.width_px=120 (repeatable)")
    ss.add_argument("--frames", type=int, default=None, metavar="N", help="stop after N frames sent, e.g. --frames 600")

    sk = sub.add_parser("stream-key", help="write a new shared key for a stream (mode 0600)",
                        description="Write 32 random bytes (hex) to FILE, mode 0600; refuses to overwrite.",
                        epilog="examples:\n  warpd stream-key ~/.m2p/stream.key\n", formatter_class=fmt)
    sk.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)
    sk.add_argument("file", metavar="FILE", help="the key file to create, e.g. stream.key")

    st = sub.add_parser("stats", help="the daemon's last second: refreshes, new vs re-warped frames, missed, timings",
                        description="Ask a running 'warpd serve' for its last second of refreshes.",
                        epilog="examples:\n  warpd stats                      # the last second, once\n"
                               "  warpd stats --watch              # every second until Ctrl-C\n"
                               "  warpd stats --json --socket /run/user/1000/m2p/warpd.sock\n", formatter_class=fmt)
    st.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)
    st.add_argument("--socket", metavar="PATH", help="the daemon's socket (default $XDG_RUNTIME_DIR/m2p/warpd.sock)")
    st.add_argument("--json", action="store_true", help="print the summary as JSON")
    st.add_argument("--watch", action="store_true", help="refresh the table every second until Ctrl-C")


def _deg(fov: Fov) -> list[float]:
    return [round(v, 9) for v in fov.degrees()]


def _pose_json(p: Pose | None) -> dict | None:
    return None if p is None else {"orientation": list(p.orientation), "position": list(p.position)}


def _warp(a: argparse.Namespace) -> int:
    from warp.context import create_context
    from warp.compositor import Compositor
    from warp.gl_limits import check_image_size, max_image_size
    from warp.gpu import EyeTextures
    from warp.image_io import read_depth, read_png, read_window_depth, write_png

    fov = parse_fov(a.fov, "--fov")
    display_fov = parse_fov(a.display_fov, "--display-fov") if a.display_fov else fov
    render_pose = parse_pose(a.render_pose, "--render-pose")
    pose = parse_pose(a.display_pose, "--display-pose")
    pose_end = parse_pose(a.display_pose_end, "--display-pose-end") if a.display_pose_end else None
    if a.blur_samples < 1 or a.blur_samples > 64:
        raise WarpError("--blur-samples", f"must be 1..64, got {a.blur_samples}")
    if a.mode != "rotation" and (a.interp != "lerp" or a.blur_samples != 1):
        raise WarpError("--mode", f"--interp and --blur-samples apply to the rotation mode only, not {a.mode}")
    if a.mode != "rotation" and not a.depth:
        raise WarpError("--depth", f"--mode {a.mode} needs a depth map (--depth IN.npy)")
    depth_range = parse_depth_range(a.depth_range) if a.depth_range else None
    if depth_range is not None and not a.depth:
        raise WarpError("--depth-range", "says how to read --depth, which is missing")
    display_size = parse_size(a.display_size) if a.display_size else None

    ctx = create_context()  # first: its limits bound the images read next
    try:
        color = read_png(a.color, max_size=max_image_size(ctx))
        if not a.depth:
            depth = None
        elif depth_range is not None:
            depth = read_window_depth(a.depth, *depth_range)
        else:
            depth = read_depth(a.depth)
        if depth is not None and depth.shape != color.shape[:2]:
            raise WarpError(a.depth, f"depth is {depth.shape[1]}x{depth.shape[0]}, colour {a.color} is {color.shape[1]}x{color.shape[0]}")
        width, height = display_size or (color.shape[1], color.shape[0])
        if display_size:
            check_image_size(ctx, width, height, "--display-size")
        display = DisplaySpec(width, height, display_fov, a.scan)
        eye = EyeBuffer(color, render_pose, fov, depth)
        options: dict[str, object] = {"edge": a.edge}
        if a.mode == "rotation":
            options.update(interp=a.interp, blur_samples=a.blur_samples)
        comp = Compositor(ctx, display, mode=a.mode, **options)
        source = EyeTextures(ctx, eye)
        image = comp.composite(source, pose, pose_end).read()
        renderer = ctx.info.get("GL_RENDERER", "unknown")
        source.release()
        comp.release()
    except moderngl.Error as err:  # a driver refusal the size checks did not foresee
        raise WarpError("GL", f"{err} (warping a {color.shape[1]}x{color.shape[0]} frame to {width}x{height})") from None
    finally:
        ctx.release()
    write_png(a.out, image)
    if a.json:
        report = {
            "command": "warp",
            "mode": a.mode,
            "edge": a.edge,
            "interp": a.interp if a.mode == "rotation" else None,
            "blur_samples": a.blur_samples,
            "input": {"color": a.color, "depth": a.depth, "depth_range_m": list(depth_range) if depth_range else None, "size": [color.shape[1], color.shape[0]], "fov_deg": _deg(fov)},
            "display": {"size": [width, height], "fov_deg": _deg(display_fov), "scan": a.scan},
            "render_pose": _pose_json(render_pose),
            "display_pose": _pose_json(pose),
            "display_pose_end": _pose_json(pose_end),
            "warp_deg": angle_between_deg(render_pose.orientation, pose.orientation),
            "warp_deg_end": angle_between_deg(render_pose.orientation, (pose_end or pose).orientation),
            "black_fraction": float((image[..., :3].max(axis=2) == 0).mean()),
            "renderer": renderer,
            "out": a.out,
        }
        print(json.dumps(report))
    return 0


def _scene(a: argparse.Namespace) -> int:
    from warp.context import create_context
    from warp.gl_limits import check_image_size
    from warp.image_io import write_png, write_png_and_depth
    from warp.scene import Scene

    pose, fov = parse_pose(a.pose, "--pose"), parse_fov(a.fov, "--fov")
    width, height = parse_size(a.size, "--size")
    ctx = create_context()
    try:
        scene = Scene(ctx)
        # the largest buffer is the multisampled colour (RGBA8 per sample; its depth is as large)
        check_image_size(ctx, width, height, "--size", bytes_per_pixel=4 * max(1, scene.samples),
                         buffer=f"{max(1, scene.samples)}x multisampled colour buffer")
        eye = scene.render(pose, fov, width, height)
        scene.release()
    except moderngl.Error as err:  # a driver refusal the size check did not foresee
        raise WarpError("--size", f"{width}x{height}: {err}") from None
    finally:
        ctx.release()
    if a.depth_out:
        write_png_and_depth(a.out, eye.color, a.depth_out, eye.depth)  # both or neither
    else:
        write_png(a.out, eye.color)
    print(f"wrote {a.out}" + (f" and {a.depth_out}" if a.depth_out else ""), file=sys.stderr)
    return 0


def _bench(a: argparse.Namespace) -> int:
    from warp.benchmark import format_results, run_benchmark, verdict

    size = parse_size(a.size, "--size") if a.size else ((270, 300) if a.quick else (1080, 1200))
    repeats = a.repeats if a.repeats is not None else (3 if a.quick else 9)
    if repeats < 1:
        raise WarpError("--repeats", f"must be >= 1, got {repeats}")
    from warp.context import create_context
    from warp.gl_limits import check_image_size

    ctx = create_context()
    try:
        # the benchmark renders its frames with the scene, whose 4x multisampled colour is the largest buffer
        samples = max(1, min(4, ctx.max_samples))
        check_image_size(ctx, *size, "--size", bytes_per_pixel=4 * samples, buffer=f"{samples}x multisampled colour buffer")
        results = run_benchmark(size, repeats=repeats, ctx=ctx)
    except moderngl.Error as err:  # a driver refusal the size check did not foresee
        raise WarpError("--size", f"{size[0]}x{size[1]}: {err}") from None
    finally:
        ctx.release()
    judged = not a.quick
    for t in results["targets"].values():
        t["verdict"] = verdict(t, judged)
    print(json.dumps(results, indent=2) if a.json else format_results(results, judged))
    return 0


def _main(args: list[str]) -> int:
    parser = build_parser()
    a = parser.parse_args(_join_negative_values(list(args)))
    if a.command == "warp":
        return _warp(a)
    if a.command == "bench":
        return _bench(a)
    if a.command == "scene":
        return _scene(a)
    if a.command in ("serve", "demo-client", "stats", "stream-server", "stream-key"):
        from warp import daemon_cli

        return {"serve": daemon_cli.serve, "demo-client": daemon_cli.demo_client, "stats": daemon_cli.stats,
                "stream-server": daemon_cli.stream_server, "stream-key": daemon_cli.stream_key}[a.command](a)
    raise AssertionError(f"unhandled command {a.command!r}")  # argparse requires one of the above


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(_main, argv)
