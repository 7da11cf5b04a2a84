"""``warpd serve --latency-tester hid``: the Oculus Latency Tester driven from the refresh loop.

The daemon calls two hooks per refresh (see :class:`TesterHook`): before the warp,
:meth:`TesterHook.before_warp` with *now* runs LibOVR's procedure (devices.latency_tester) and
says what the patch shows (black, white, or nothing); the flip and its start-test report happen
at that instant, the instant the refresh reads its pose. After the warp,
:meth:`TesterHook.draw` paints the patch, a head-locked square at a named scan position
(``first``, ``middle``, ``last``; default middle), over the warped image, and
:meth:`TesterHook.after_refresh` takes the refresh's record and the photon time of the patch's
line, so each flip is tied to the refresh that first showed it.

When a test completes, its result (LibOVR's figure) is put beside the daemon's own figure for
the same quantity, from each counted flip's start-test instant to the photon time of the patch
line in the refresh that showed it (``decision_to_photon_ms``; and ``pose_to_photon_ms`` from
that refresh's pose sample), and beside the model's view latency at the same scan position
(:func:`model_prediction`, m2p's daemon model ``configs/pipelines/warpd.toml`` by default), with
the differences. All of it is ``latency_test`` in the daemon's stats.

The model is run through ``vr-latency budget --json`` in a child process: warp/ may not import
latency/ (layers import upward only), and the command line is latency's public interface.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from devices.latency_tester import LatencyProcedure, Timing
from warp.errors import WarpError
from warp.scan import scanline_of

__all__ = ["TesterHook", "patch_geometry", "model_prediction", "POSITIONS"]

POSITIONS = ("first", "middle", "last")
KEEP_TESTS = 16


def patch_geometry(display, at: str = "middle", size_px: int | None = None) -> dict:
    """Where the patch goes on the panel: ``lines`` [a, b) of scan positions centred on the named
    position (clamped to the panel), ``line`` (a + half the size: the position whose photon time
    the tester sees, when half the patch has switched), ``size_px``, and ``rects``: per eye (0
    left, 1 right), (x, y_top, w, h) in that eye's displayed pixels."""
    if at not in POSITIONS:
        raise WarpError("--tester-at", f"must be first, middle or last, got {at!r}")
    spec, lines = display.spec, display.timing.lines
    w, h = spec.width_px, spec.height_px
    size = size_px or max(2, 2 * (min(w, h) // 16))
    size = min(size, display.eye_lines, w, h)
    centre = {"first": 0, "middle": lines // 2, "last": lines - 1}[at]
    a = int(np.clip(centre - size // 2, 0, lines - size))
    b = a + size
    vertical = spec.scan_direction in ("top-to-bottom", "bottom-to-top")
    rects = {}
    eyes = (0, 1) if display.eyes == "sequential" else (0,)
    for e in eyes:
        off = display.eye_offset(e)
        lo, hi = max(a, off), min(b, off + display.eye_lines)
        if lo >= hi:
            continue
        # the eye's pixels whose scanline lies in [lo - off, hi - off)
        s = scanline_of(w, h, spec.scan_direction)
        if vertical:
            rows = np.nonzero((s[:, 0] >= lo - off) & (s[:, 0] < hi - off))[0]
            x0 = (w - size) // 2
            rects[e] = (x0, int(rows.min()), size, int(rows.size))
        else:
            cols = np.nonzero((s[0] >= lo - off) & (s[0] < hi - off))[0]
            y0 = (h - size) // 2
            rects[e] = (int(cols.min()), y0, int(cols.size), size)
    return {"at": at, "lines": [a, b], "line": a + size // 2, "size_px": size, "rects": rects}


def model_prediction(pipeline: str, headset: str, sets: list[str], at: str, timeout_s: float = 300.0) -> dict:
    """The model's view latency at scan position ``at``: ``vr-latency budget PIPELINE --headset
    HEADSET --set ... --json`` in a child process (see the module docstring). A failure is a
    one-line :class:`WarpError` naming ``--pipeline``."""
    cmd = [sys.executable, "-m", "latency", "budget", pipeline, "--headset", headset, "--json"]
    for s in sets:
        cmd += ["--set", s]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise WarpError(f"--pipeline {pipeline}", f"the model did not finish in {timeout_s:g} s") from None
    if out.returncode != 0:
        last = (out.stderr.strip().splitlines() or ["failed"])[-1]
        raise WarpError(f"--pipeline {pipeline}", last.removeprefix("error: "))
    b = json.loads(out.stdout)
    view = b["view_latency_ms"][at]          # first, middle, last along the scan
    return {"pipeline": pipeline, "headset": headset, "sets": list(sets), "at": at,
            "view_latency_ms": view["mean"], "view_latency_p50_ms": view["p50"]}


class TesterHook:
    """The tester in the loop. ``tester``: an open :class:`devices.latency_tester.LatencyTester`
    (or anything with ``send``, ``take``, ``failure``, ``stats``, ``close``); ``display``: the
    daemon's VirtualDisplay; ``model``: :func:`model_prediction`'s dict or None; ``rng``: the
    settle's randomness; ``log``: callable(str) for the one-line results and errors."""

    def __init__(self, tester, display, *, rng: np.random.Generator, at: str = "middle", size_px: int | None = None,
                 model: dict | None = None, log=None, timing: Timing = Timing(), auto_start: bool = True) -> None:
        self.tester, self.display, self.model, self.log = tester, display, model, log
        self.patch = patch_geometry(display, at, size_px)
        self.line = self.patch["line"]
        self.procedure = LatencyProcedure(rng, timing, display_feedback=True)
        self.tests: list[dict] = []
        self.errors: list[str] = []
        self._flips: dict[int, dict] = {}
        self._drawn = None                 # the colour the refresh draws (None: no patch)
        self._change_ns: int | None = None  # when it was decided, until an image showing it is on the panel
        self._pending = None               # the flip (measurement) that decision was, if it was one
        self._attached = False
        self._auto = auto_start
        self._reported = None

    # -- the hooks
    def before_warp(self, now_ns: int):
        """Run the procedure at ``now_ns`` (this refresh's pose-read instant); the patch colour
        to draw (R, G, B) or None."""
        p = self.procedure
        if not self._attached:
            self._attached = True
            self._send(p.attach(now_ns))
            if self._auto:
                self._send(p.begin(now_ns))
        if self.tester.failure is not None:
            line = f"latency tester: {self.tester.failure}"
            if p.running:
                self._send(p.abort(line))
                self._finish()
            elif line not in self.errors:        # gone while idle: said once all the same
                self.errors.append(line)
                if self.log is not None:
                    self.log(f"warpd: {line}; the display keeps refreshing")
            return None
        for arrival, report in self.tester.take():
            self._send(p.feed(report, arrival))
        self._send(p.step(now_ns))
        if p.color != self._drawn:
            self._drawn, self._change_ns, self._pending = p.color, (now_ns if p.color is not None else None), p.flipped
        self._finish()
        return p.color

    def draw(self, targets, color) -> None:
        """Paint the patch in ``color`` (R, G, B bytes) on the eyes' display targets."""
        rgba = (color[0] / 255.0, color[1] / 255.0, color[2] / 255.0, 1.0)
        for e, rect in self.patch["rects"].items():
            targets[e].clear(rgba, scissor=rect)
            targets[e].use()

    def after_refresh(self, row: dict, photon_patch_ns: int, image_done_ns: int) -> None:
        """A vsync just recorded (the daemon's row: what the panel showed then), the photon time
        of the patch line at it, and when the image it showed was complete (ns). A colour change
        (a flip, or a step of the calibration) is shown at the first vsync whose image was complete
        after it (the patch is drawn into every image from then on): the procedure learns that
        photon time (its settles count from it) and a flip records that refresh; ``late``: that
        vsync is not the one the flip's refresh aimed at (:meth:`_on_time`)."""
        if self._change_ns is None or image_done_ns < self._change_ns:
            return
        self._change_ns = None
        self.procedure.shown(photon_patch_ns)
        m, self._pending = self._pending, None
        if m is None:
            return
        self._flips[m.command_id] = {"refresh": int(row["refresh"]), "vsync_ns": int(row["vsync"]),
                                     "pose_sample_ns": int(row["pose_sample"]), "start_ns": int(m.start_ns),
                                     "photon_ns": int(photon_patch_ns),
                                     "late": not self._on_time(row, m.start_ns, image_done_ns)}

    @staticmethod
    def _on_time(row: dict, start_ns: int, image_done_ns: int) -> bool:
        """The flip is shown at the vsync its own refresh aimed at: that vsync's refresh made the
        flip (within its warp) and the image shown is that refresh's own (not a late one, nor one
        replaced before it was shown)."""
        a, b = int(row["warp_start"]), int(row["warp_end"])
        return a >= 0 and a <= start_ns <= b and b == int(image_done_ns)

    # -- results
    def _send(self, reports) -> None:
        for r in reports:
            self.tester.send(r)

    def _finish(self) -> None:
        p = self.procedure
        if p.result is not None and self._reported is not p.result:
            self._reported = p.result
            self.tests.append(self._test_json(p.result))
            del self.tests[:-KEEP_TESTS]
            if self.log is not None:
                self.log(self.summary_line(self.tests[-1]))
        elif p.error is not None and self._reported != p.error:
            self._reported = p.error
            line = p.error if p.error.startswith("latency tester") else f"latency tester: {p.error}"
            self.errors.append(line)
            if self.log is not None:
                self.log(f"warpd: {line}; the display keeps refreshing")

    def _test_json(self, result) -> dict:
        counted = [m for m in result.measurements if m.counted]
        flips = [self._flips.get(m.command_id) for m in counted]
        shown = [f for f in flips if f is not None]
        out = {"measured_ms": result.latency_ms, **{k: v for k, v in result.to_json().items() if k != "latency_ms"}}
        daemon = None
        if len(shown) == len(counted):
            daemon = {"decision_to_photon_ms": round(float(np.mean([f["photon_ns"] - f["start_ns"] for f in shown])) / 1e6, 4),
                      "pose_to_photon_ms": round(float(np.mean([f["photon_ns"] - f["pose_sample_ns"] for f in shown])) / 1e6, 4),
                      "at": self.patch["at"], "scan_position": self.line, "late_flips": sum(f["late"] for f in shown)}
        out["measurements"] = [dict(j, **(self._flips.get(j["command_id"]) or {})) for j in out["measurements"]]
        out["daemon"] = daemon
        out["model"] = self.model
        diff = {}
        if daemon is not None:
            diff["measured_minus_daemon_ms"] = round(result.latency_ms - daemon["decision_to_photon_ms"], 4)
        if self.model is not None:
            diff["measured_minus_model_ms"] = round(result.latency_ms - self.model["view_latency_ms"], 4)
        out["difference"] = diff
        return out

    def summary_line(self, t: dict) -> str:
        d, m, diff = t["daemon"], t["model"], t["difference"]
        text = (f"warpd: latency tester {t['measured_ms']:.1f} ms (black to white {t['black_to_white_ms']['mean']:.1f}, "
                f"white to black {t['white_to_black_ms']['mean']:.1f}, USB round trip {t['round_trip_ms']['mean']:.2f})")
        if d is not None:
            text += (f"; daemon {d['decision_to_photon_ms']:.2f} ms flip-to-photon at the {self.patch['at']} scan position "
                     f"(pose-to-photon {d['pose_to_photon_ms']:.2f}), difference {diff['measured_minus_daemon_ms']:+.2f}")
        if m is not None:
            text += f"; model {m['pipeline']} {m['view_latency_ms']:.2f} ms, difference {diff['measured_minus_model_ms']:+.2f}"
        return text

    def stats(self, compact: bool = False) -> dict:
        """``latency_test`` of the daemon's stats; ``compact`` (the wire's ``warpd stats``, whose
        payload is bounded): the last test only, without its per-flip measurements."""
        p = self.procedure
        tests = list(self.tests)
        if compact:
            tests = [{k: v for k, v in t.items() if k != "measurements"} for t in tests[-1:]]
        return {"state": p.state, "error": self.errors[-1] if self.errors else None,
                "errors": list(self.errors[-4:] if compact else self.errors),
                "patch": {k: v for k, v in self.patch.items() if k != "rects"} | {"rects": {str(k): list(v) for k, v in self.patch["rects"].items()}},
                "tests": tests, "tests_completed": len(self.tests), "stale_answers": p.stale, "tester": dict(self.tester.stats),
                "model": self.model}

    def close(self) -> None:
        self.tester.close()
