"""``warpd serve``: the compositor daemon's loop.

One thread does everything that decides when (the tracker reads its device on its own thread):

1. ask the pacer (:class:`warp.pacing.CompositorPacer`) when to wake for the next vsync;
2. until then serve the clients (a ``selectors`` loop whose timeout ends ``spin_ns`` before the
   wake-up), then spin the last fraction of a millisecond;
3. take the newest complete client frame (uploaded to GPU textures when its END_FRAME arrived),
   else the last one again (re-warp); take the newest pose and predict it to the first and last
   scanline's photon time of each eye (per band, racing the beam, with ``--continuous``); warp;
   past the maximum warp age fade to black (warp.limits); wait for the GPU;
4. record the refresh (warp.daemon.records), tell the pacer what happened, feed the sink.

The display is virtual: vsyncs on the monotonic clock at the headset's refresh, photon times per
scanline from warp.pacing.DisplayTiming, exactly as the model computes them.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import os
import selectors
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from devices.atomic import atomic_write_many
from devices.errors import M2PError
from devices.pose import IDENTITY, Pose
from warp.compositor import Compositor
from warp.continuous import BandView
from warp.daemon.headset import VirtualDisplay
from warp.daemon.records import BLACK, NEW, NONE, OTHER, REPEAT, REWARP, SAMPLED_LINES, Image, Panel, RecordRing, miss_cause, summary
from warp.daemon.clients import ClientFrame, ClientService
from warp.daemon.session import FrameGrant, Session
from warp.daemon.trackers import PoseAgeLog
from warp.daemon.wire import listen
from warp.errors import WarpError
from warp.eye import IPD_M, EyeBuffer, Fov, eye_pose
from warp.gpu import DisplayTarget
from warp.limits import fade_gain
from warp.pacing import CALIBRATION_WARPS, VsyncClock, band_calibration_ns, band_of, band_pacer, calibrated_work_ns, feasibility, frame_pacer
from warp.refresh import RefreshLoop, drive_blocking
from warp.scan import bands as scan_bands
from warp.daemon.stages import STAGES, StageLog, stage_times_ns

__all__ = ["Daemon", "ServeOptions", "IPD_M", "eye_pose"]

SPIN_NS = 500_000
"""The loop sleeps in select() until this long before a wake-up, then spins (busy-waits)."""
FINE_POLL_NS = 200_000
"""In the last millisecond before a wake-up the loop polls its clients this often (ns)."""
SWITCH_INTERVAL_S = 0.0005
"""Python's thread switch interval while serving (default 5 ms): how long the tracker's thread may
keep the interpreter lock when the refresh loop wants it back."""


POSE_READ = "snapshot"
"""How the loop reads the newest pose: ``snapshot``: the tracker's lock-free snapshot
(:meth:`devices.tracker.Tracker.snapshot`, extrapolated to the photon times on the loop's own
copy); ``history``: :meth:`~devices.tracker.Tracker.state` and the pose history's lookup, each
under a lock the tracker's thread takes too (the way before the snapshot, kept so
bench/warpd_daemon.py can compare the two in one run)."""

STREAM_KEY = "stream"
"""The selector key of the network source's wake-up descriptor (client sessions are keyed by int)."""

GC_SLACK_NS = 3_000_000
"""Collect garbage only when the next wake-up is at least this far away (ns)."""
GC_FULL_EVERY = 600
"""A full collection every this many refreshes (in slack time)."""

REALTIME_PRIORITY = 10
"""SCHED_FIFO priority the refresh loop asks for with ``--realtime`` (like Monado's compositor
thread): a wake-up then preempts ordinary work instead of queueing behind it. Without the
permission it runs as is. Opt-in: on a small machine a real-time process that spins can starve
everything else, and children inherit the policy unless it is reset on fork (it is)."""


def _realtime() -> str:
    """Put the calling thread under SCHED_FIFO when allowed, and the process's other threads (the
    tracker's; not the metrics server's, whose request threads must not be created under a raised
    priority) one step below it: they share the interpreter lock with the
    loop, and one of them preempted by an ordinary process while it holds the lock would hold
    the loop up (priority inversion). Returns what the loop runs under."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(REALTIME_PRIORITY))
    except (OSError, AttributeError) as err:
        return f"SCHED_OTHER ({getattr(err, 'strerror', None) or 'no real-time scheduling'})"
    from warp.daemon.metrics import METRICS_THREAD_NAME

    me = threading.get_native_id()
    for t in threading.enumerate():
        if t.name.startswith(METRICS_THREAD_NAME):
            continue   # the HTTP server and its requests stay ordinary: they read a published snapshot (metrics.py)
        if t.native_id is not None and t.native_id != me:
            try:
                os.sched_setscheduler(t.native_id, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(REALTIME_PRIORITY - 1))
            except OSError:
                pass
    return f"SCHED_FIFO {REALTIME_PRIORITY}"


@dataclass
class ServeOptions:
    socket_path: Path
    mode: str = "rotation"
    bands: int = 0                     # 0: one warp per refresh; N: continuous warp in N bands
    predict: str = "velocity"          # velocity | none
    frames: int | None = None          # stop after N refreshes
    stats_out: Path | None = None
    margin_ns: int = 1_000_000
    spin_ns: int = SPIN_NS
    ring: int = 65536
    log: object = None                 # callable(str) for status lines (stderr)
    realtime: bool = False             # --realtime: the loop under SCHED_FIFO (when permitted)
    pattern: str | None = None         # --pattern rig: shown until a client sends a frame (warp.daemon.pattern)


class _DaemonShow:
    """The daemon's side of the one refresh loop (warp.refresh.Show)."""

    def __init__(self, d: "Daemon") -> None:
        self.take, self.warp, self.warp_band = d._take, d._warp_refresh, d._warp_band


class Daemon(ClientService):
    """The compositor daemon: ``run()`` serves until ``--frames`` refreshes or a signal."""

    def __init__(self, ctx, display: VirtualDisplay, tracker, options: ServeOptions, sink=None, head=None, metrics=None, clock=time.monotonic_ns,
                 latency_test=None, stream=None) -> None:
        self.ctx, self.display, self.tracker, self.opt = ctx, display, tracker, options
        self.latency_test = latency_test   # warp.daemon.latency_test.TesterHook (--latency-tester) or None
        self.sink, self.head, self.metrics, self.now = sink, head, metrics, clock
        d = display
        self.spec = d.spec
        self.comps = [Compositor(ctx, d.spec, mode=options.mode) for _ in range(2)]
        self.targets = [DisplayTarget(ctx, d.spec.width_px, d.spec.height_px) for _ in range(2)]
        sequential = d.eyes == "sequential"
        if options.bands and not 1 <= options.bands <= d.timing.lines:
            raise WarpError("--continuous", f"need 1..{d.timing.lines} bands (the panel's scanlines), got {options.bands}")
        if options.bands and sequential and options.bands % 2:
            raise WarpError("--continuous", f"this panel scans one eye after the other: BANDS (band warps a refresh across the panel) must be even, half in each eye, got {options.bands}")
        self.pacer = frame_pacer(d.period_ns, d.timing.delay_ns, options.margin_ns)
        self.band_pacer = None
        self._positions = np.rint(np.linspace(0, d.timing.lines - 1, SAMPLED_LINES)).astype(np.int64)
        if options.bands:
            self.band_pacer = band_pacer(d.period_ns, options.bands, d.timing.delay_ns, options.margin_ns)
            self._bands = self._band_geometry()
            self._line_band = band_of(self._positions, d.timing.lines, options.bands)
        self.loop = RefreshLoop(self.pacer, lambda: self.clock, lambda: self.now(), _DaemonShow(self), band_pacer=self.band_pacer,
                                band_deadlines=(lambda v, v_next: d.timing.band_starts_ns(v, v_next, options.bands).tolist()) if options.bands else None,
                                first_band_ns=d.timing.vblank_ns)
        self.panel = Panel(unexplained_cause=OTHER)
        self._feasible = None
        self._new = self._faded = False
        self._samples = np.zeros(SAMPLED_LINES, np.int64)
        self._served_until = -1
        self._pose_read_ns = 0
        self._stale_seen = False
        self._polled = True
        self.calibration_ns = 0
        self.ring = RecordRing(options.ring)
        self.counters = {"connections": 0, "clients_connected": 0, "clients_dropped": 0, "clients_left": 0, "tracker_errors": 0,
                         "tracker_error": None, "tracker_ended": False, "tracker_stale_refreshes": 0,
                         "tracker_events": {}, "errors": [], "stopped_by": None, "feasible": True}
        self.sessions: dict[int, Session] = {}
        self._next_session = 1
        self.current: ClientFrame | None = None
        self.pending: ClientFrame | None = None
        self._spare: list[ClientFrame] = []
        self._stop: str | None = None
        self._sel = selectors.DefaultSelector()
        self.sock: socket.socket | None = None
        self.clock: VsyncClock | None = None
        self._held_pose: tuple[int, Pose] | None = None
        self._patch = None                 # the latency tester's patch colour this refresh (None: none)
        self._snap = None                  # the tracker snapshot the current refresh's pose came from
        self._tracker_samples = 0
        self.pose_ages = PoseAgeLog(options.ring)   # now - pose sample at each read (pose_age_ms)
        self.stream = stream               # warp.stream.source.NetworkSource (--source) or None
        self.stages = StageLog(options.ring)        # per streamed frame taken: ALVR's stage times
        self._stream_lead_ns = 0           # pose sent up -> the middle line's photons of the refresh that first shows its frame (EWMA)

    # -- lifecycle -------------------------------------------------------------------------------
    def _log(self, text: str) -> None:
        if self.opt.log is not None:
            self.opt.log(text)

    def request_stop(self, why: str) -> None:
        self._stop = why

    def open(self) -> None:
        self.sock = listen(self.opt.socket_path)
        self._sel.register(self.sock, selectors.EVENT_READ, None)
        if self.stream is not None:
            self._sel.register(self.stream.wake_fd, selectors.EVENT_READ, STREAM_KEY)

    def _calibrate(self) -> None:
        """Warm the GL pipeline up (shader compilation, first-use costs) and seed the pacer with the
        measured cost of a whole refresh's warp, before the first vsync is targeted."""
        w, h = self.spec.width_px, self.spec.height_px
        color = np.zeros((h, w, 4), np.uint8)
        color[..., 3] = 255
        depth = np.full((h, w), 5.0, np.float32) if self.opt.mode != "rotation" else None
        frame = self._new_frame(depth is not None)
        for e in range(2):
            frame.textures[e].update(EyeBuffer(color, IDENTITY, self.spec.fov, depth))
        times = []
        still = lambda times: ([IDENTITY] * len(times), 0)  # noqa: E731
        v, v_next = self.clock.time(1), self.clock.time(2)
        for _ in range(CALIBRATION_WARPS):
            t0 = self.now()
            self._begin_image(frame)
            if self.opt.bands:
                for b in range(self.opt.bands):
                    self._draw_band(frame, b, v, v_next, still)
            else:
                self._warp_all(frame, still, v, v_next)
            self.ctx.finish()
            times.append(self.now() - t0)
        self._spare.append(frame)
        work = self.calibration_ns = calibrated_work_ns(times)
        if self.opt.bands:
            self.band_pacer.observe_work(band_calibration_ns(work, self.opt.bands))
        else:
            self.pacer.observe_work(work)
        p = self._pacer()
        self._log(f"warpd: calibrated: a refresh's warp takes {work / 1e6:.2f} ms ({100 * work / self.display.period_ns:.0f}% of the period); "
                  f"compositor time {p.comp_time_ns / 1e6:.2f} ms" + (f" a band ({self.opt.bands} band warps a refresh)" if self.opt.bands else ""))
        self._feasibility_check()

    def _pacer(self):
        """The pacer that wakes the loop: the band pacer with ``--continuous``, else the frame's."""
        return self.band_pacer if self.opt.bands else self.pacer

    def close(self) -> None:
        for s in list(self.sessions.values()):
            self._drop(s, None, counted=False)
        if self.sock is not None:
            try:
                self._sel.unregister(self.sock)
            except (KeyError, ValueError):
                pass
            self.sock.close()
            self.sock = None
            try:
                os.unlink(self.opt.socket_path)
            except FileNotFoundError:
                pass
        self._sel.close()
        for f in [self.current, self.pending, *self._spare]:
            if f is not None:
                self._release_frame(f)
        self.current = self.pending = None
        self._spare = []
        for c in self.comps:
            c.release()
        for t in self.targets:
            t.release()
        if self.sink is not None:
            self.sink.close()
        if self.latency_test is not None:
            self.latency_test.close()
        self._end_stream()

    def _end_stream(self) -> None:
        """Stop the network source (its counters are final from here on)."""
        if self.stream is not None:
            try:
                self._sel.unregister(self.stream.wake_fd)
            except (KeyError, ValueError, OSError):
                pass
            self.stream.stop()

    # -- statistics --------------------------------------------------------------------------------
    def stats(self, last: int | None = None) -> dict:
        c = dict(self.counters)
        c["clients"] = self._clients_now()
        c["comp_time_ms"] = round(self._pacer().comp_time_ns / 1e6, 4)
        c["calibrated_warp_ms"] = round(self.calibration_ns / 1e6, 4)
        c["calibration_ns"] = self.calibration_ns
        c["clock_phase_ns"] = self.clock.phase_ns if self.clock is not None else None
        c["margin_ms"] = round(self._pacer().margin_ns / 1e6, 4)
        c["period_ms"] = round(self.display.period_ns / 1e6, 4)
        c["mode"] = self.opt.mode
        c["bands"] = self.opt.bands
        c["headset"] = self.display.name
        c["tracker_samples"] = self._tracker_samples
        c["size"] = [self.spec.width_px, self.spec.height_px]
        c["pose_age_ms"] = self.pose_ages.summary(last)
        if self.latency_test is not None:
            c["latency_test"] = self.latency_test.stats(compact=last is not None)  # the wire's stats are small
        if self.stream is not None:
            c["stream"] = self.stream.stats()
            c["stream"]["frames_taken"] = self.stages.count
            c.update(self.stages.summary(last))
        return summary(self.ring.rows(last), self.ring.lines(last), c)

    def write_stats(self, stats: dict | None = None) -> None:
        """``--stats-out``: ``stats`` (default: :meth:`stats` now), the per-refresh CSV and, with a
        network source, the stage times, all or none."""
        if self.opt.stats_out is None:
            return
        out = Path(self.opt.stats_out)
        csv_path = out.with_suffix(".csv")
        text, rows = json.dumps(stats if stats is not None else self.stats(), indent=2) + "\n", self.ring.csv_text()
        files = [(out, lambda f: f.write(text), False), (csv_path, lambda f: f.write(rows), False)]
        if self.stream is not None:     # RUN-stages.csv: each streamed frame's stage times (the model's --set inputs)
            stages = self.stages.csv_text()
            files.append((out.with_name(out.stem + "-stages.csv"), lambda f: f.write(stages), False))
        atomic_write_many(files, error=WarpError)

    def _pose_sample(self) -> tuple[int, Pose]:
        """(time, pose) of the newest tracker sample; the last one held when the tracker fails.
        With :data:`POSE_READ` ``snapshot`` the tracker's published snapshot is kept for
        :meth:`_predicted_many` (no lock is taken on the way)."""
        self._snap = None
        try:
            snapshot = getattr(self.tracker, "snapshot", None) if POSE_READ == "snapshot" else None
            if snapshot is not None:
                self._snap = snapshot()
                st = self.tracker.state_of(self._snap)
            else:
                st = self.tracker.state()
            self._tracker_samples = st.samples
            if st.samples > 0:
                self._held_pose = (st.t_ns, st.pose)
                self.pose_ages.add(self.now() - st.t_ns)
            if st.stale:
                self._stale_seen = True     # counted once per refresh (see _refresh)
        except M2PError as err:
            self._tracker_failed(err)
        except Exception as err:  # noqa: BLE001 - a driver's own error type: the display goes on
            self._tracker_failed(WarpError("tracker", repr(err)))
        if self._held_pose is None:
            return self.now(), IDENTITY
        return self._held_pose

    def _tracker_failed(self, err: M2PError) -> None:
        self.counters["tracker_errors"] += 1
        if self.counters["tracker_error"] is None:
            self.counters["tracker_error"] = err.line()
            self._log(f"warpd: tracker failed, holding the last pose: {err.line()}")

    def _predicted(self, sample: tuple[int, Pose], t_ns: int) -> Pose:
        return self._predicted_many(sample, [t_ns])[0]

    def _predicted_many(self, sample: tuple[int, Pose], times: list[int]) -> list[Pose]:
        """The head poses at ``times`` (photon times): the pose history's prediction (bounded
        extrapolation by angular velocity) from one snapshot, or the sample held (--predict none,
        or a failed tracker)."""
        if self.opt.predict == "none" or self.counters["tracker_error"] is not None:
            return [sample[1]] * len(times)
        t = np.asarray(times, dtype=np.int64)
        try:
            snap = self._snap
            if snap is not None and snap.newest.t_ns == sample[0] and (t > snap.newest.t_ns).all():
                q, p, _, _ = snap.newest.extrapolate(t)     # the lookup's own answer, on the snapshot's copy
            else:
                q, p, _ = self.tracker.history.get_many(t)
        except M2PError:
            return [sample[1]] * len(times)
        return [Pose.from_unit(q[i].tolist(), p[i].tolist()) for i in range(len(times))]   # the history's own unit rows

    def _poses_for(self, times: list[int]) -> tuple[list[Pose], int]:
        """(head poses at ``times``, the time of the pose sample they come from); the time the
        tracker read took is added to the refresh's ``pose_read``."""
        t0 = self.now()
        sample = self._pose_sample()
        self._pose_read_ns += self.now() - t0
        return (self._predicted_many(sample, times) if times else []), sample[0]

    # -- the refresh ---------------------------------------------------------------------------------
    def _wait_for(self, t_ns: int) -> bool:
        """The loop's wait (warp.refresh.drive_blocking): False when the daemon is stopping."""
        self._wait_until(t_ns)
        return self._stop is None

    def _wait_until(self, t_ns: int) -> None:
        """Serve clients until ``spin_ns`` before ``t_ns`` (select in whole milliseconds, then a
        short sleep), then spin to it. Clients are polled at least once a refresh: a budget that
        fills the period must not starve them (their service then makes the wake-up late, a miss
        counted as ``client_slack``)."""
        spin = self.opt.spin_ns
        polled = self._polled
        self._polled = True
        while self._stop is None:
            left = t_ns - self.now()
            if left <= spin and polled:
                break
            if left < spin + 1_000_000 and polled:
                # epoll's timeout is whole milliseconds, rounded up by Python: the last stretch is
                # nanosleeps (microsecond resolution; no timer slack under SCHED_FIFO) of at most
                # FINE_POLL_NS, polling the clients between them: a client frame that ends just
                # before the wake-up (its margin) is still taken for this refresh
                self._serve_ready(0)
                left = t_ns - self.now()
                if left > spin:
                    time.sleep(min(left - spin, FINE_POLL_NS) * 1e-9)
                continue
            polled = True
            self._serve_ready(max(0, (left - spin) // 1_000_000) * 1e-3)
        while self.now() < t_ns:
            pass

    def _serve_ready(self, timeout_s: float) -> None:
        """Serve every client (and connection) ready within ``timeout_s``."""
        for key, _ in self._sel.select(timeout=timeout_s):
            if key.data is None:
                self._accept()
            elif key.data is STREAM_KEY:
                self._stream_ready()
            else:
                s = self.sessions.get(key.data)
                if s is not None:
                    self._serve(s)
            self._served_until = self.now()

    def _photon(self, v: int, v_next: int, positions):
        return self.display.timing.photon_ns(v, v_next, positions)

    def _eye_positions(self, eye: int) -> tuple[int, int]:
        off = self.display.eye_offset(eye)
        return off, off + self.display.eye_lines - 1

    def _age(self, frame: ClientFrame, photon_ns: int) -> int:
        return int(photon_ns - frame.grant.display_ns) if frame.grant is not None else 0

    def _layers_for(self, frame: ClientFrame, eye: int) -> list:
        return [q for vis, q in frame.quads if vis in (0, eye + 1)]

    # -- the warp (the refresh loop's Show: warp.refresh.RefreshLoop calls these) ------------------
    def _take(self) -> ClientFrame | None:
        """What this refresh shows, the one place it is decided: the newest complete client frame
        (a new one when END_FRAME brought one since the last refresh), else the last one again
        (re-warp), None before any client frame (an idle clear)."""
        self._new = self.pending is not None
        if self._new:
            self._recycle(self.current)
            self.current, self.pending = self.pending, None
            if self.current.stream is not None:    # ALVR's "dequeued": the decoder queue ends here
                times = stage_times_ns(self.current.stream, self.now())
                self.stages.add(times)
                if self.metrics is not None:
                    self.metrics.stream_frame(times[:len(STAGES)])
        return self.current

    def _stream_ready(self) -> None:
        """The network source published a decoded frame: upload it to GPU textures (as END_FRAME
        does a client's) as the pending frame, its grant's frame start the instant its pose was
        sent up (so content age runs from there) and its display time the one that pose was
        predicted to (the warp-age limits count from there, as for a client frame)."""
        f = self.stream.newest()
        if f is None:
            return
        w = self.spec.width_px
        frame = self._new_frame(False)
        head, m = f.render_pose, f.msg
        for e in range(2):
            frame.textures[e].update(EyeBuffer(f.image[:, e * w:(e + 1) * w], eye_pose(head, e), Fov(*m.fov)))
        frame.grant = FrameGrant(m.frame_id, -1, m.target_client, m.sent_client)
        frame.session_id, frame.stream = -1, f
        self._recycle(self.pending)
        self.pending = frame

    def _offer_pose_up(self, r) -> None:
        """Once a refresh: the pose sample this refresh read, predicted to when a frame rendered
        at it should be shown (now + the measured lead), offered to the network source."""
        f = r.frame
        if self._new and f is not None and f.stream is not None:
            t = self.display.timing
            lead = int(t.photon_ns(r.vsync, r.next_vsync, t.lines // 2)) - f.grant.issued_ns
            self._stream_lead_ns = lead if self._stream_lead_ns == 0 else int(0.9 * self._stream_lead_ns + 0.1 * lead)
        sample = self._held_pose if self._held_pose is not None else (self.now(), IDENTITY)
        target = self.now() + self._stream_lead_ns
        self.stream.offer_pose(sample[0], target, self._predicted(sample, target))

    def _begin_image(self, frame: ClientFrame | None) -> None:
        self._faded = False            # a fade was applied to some line
        self._black = frame is not None  # ... and every line was faded out (cleared by any lit line)
        self._samples = np.zeros(SAMPLED_LINES, np.int64)
        if frame is not None:
            for e in range(2):
                self.comps[e].layers = self._layers_for(frame, e)

    def _warp_refresh(self, frame: ClientFrame | None, n: int, v: int, v_next: int) -> int:
        """One warp for the whole refresh at ``v`` (or a clear without a client frame); returns
        when the GPU was done (ns)."""
        self._begin_image(frame)
        # latency-tester hook, before the warp: what the tester's patch shows (None: no patch)
        self._patch = self.latency_test.before_warp(self.now()) if self.latency_test is not None else None
        if frame is None:
            for t in self.targets:
                t.clear()
            self._samples[:] = self._poses_for([])[1]
        else:
            self._warp_all(frame, self._poses_for, v, v_next)
        if self._patch is not None:
            self.latency_test.draw(self.targets, self._patch)
        self.ctx.finish()
        return self.now()

    def _warp_band(self, frame: ClientFrame | None, b: int, deadline: int, n: int, v: int, v_next: int) -> int:
        """Band ``b`` (scan order across the panel) of the refresh at ``v``; returns when the GPU
        was done (ns)."""
        if b == 0:
            self._begin_image(frame)
            self._patch = self.latency_test.before_warp(self.now()) if self.latency_test is not None else None
            for t in self.targets:
                t.clear()
        if frame is not None:
            self._draw_band(frame, b, v, v_next, self._poses_for)
        elif b == 0:
            self._samples[:] = self._poses_for([])[1]
        if self._patch is not None and b == self.opt.bands - 1:    # the tester's patch, after the last band
            self.latency_test.draw(self.targets, self._patch)
        if frame is None and self._patch is None:
            return self.now()
        self.ctx.finish()
        return self.now()

    def _warp_all(self, frame: ClientFrame, poses_for, v: int, v_next: int) -> None:
        """Warp both eyes of ``frame`` for the refresh at ``v`` in one go (the pose predicted to
        each eye's first and last line's photon time from one sample); ``poses_for(times)`` gives
        (head poses, pose sample time)."""
        limits = self.comps[0].limits
        photons = [int(self._photon(v, v_next, pos)) for e in range(2) for pos in self._eye_positions(e)]
        heads, first_sample = poses_for(photons)   # one pose sample for the whole refresh
        for e in range(2):
            pa, pb = photons[2 * e], photons[2 * e + 1]
            age_a, age_b = self._age(frame, pa), self._age(frame, pb)
            self._fade(age_a, age_b, limits)
            self.comps[e].composite(frame.textures[e], eye_pose(heads[2 * e], e), eye_pose(heads[2 * e + 1], e), self.targets[e],
                                    age_ns=age_a if frame.grant else None, age_end_ns=age_b if frame.grant else None)
        self._samples[:] = first_sample

    def _fade(self, age_a: int, age_b: int, limits) -> None:
        """Note the fade of lines aged ``age_a`` .. ``age_b`` (warp.limits.fade_gain)."""
        self._faded |= fade_gain(max(age_a, age_b), limits) < 1.0
        self._black &= fade_gain(min(age_a, age_b), limits) == 0.0

    def _band_geometry(self) -> list[tuple[tuple[int, ...], int, object]]:
        """(eyes drawn, scan offset of the eye, band in eye scanlines) of each band warp, in scan
        order across the panel: ``--continuous BANDS`` is BANDS band warps a refresh, the panel's
        scanlines split in BANDS (both eyes in each band on a simultaneous panel; half the bands in
        each eye, one eye after the other, on a sequential one)."""
        w, h, d = self.spec.width_px, self.spec.height_px, self.spec.scan_direction
        if self.display.eyes != "sequential":
            return [((0, 1), 0, band) for band in scan_bands(w, h, d, self.opt.bands)]
        first = 0 if self.display.eye_offset(0) == 0 else 1
        per_eye = scan_bands(w, h, d, self.opt.bands // 2)
        return [((e,), self.display.eye_offset(e), band) for e in (first, 1 - first) for band in per_eye]

    def _draw_band(self, frame: ClientFrame, b: int, v: int, v_next: int, poses_for) -> None:
        group, off, band = self._bands[b]
        limits = self.comps[0].limits
        pa = int(self._photon(v, v_next, off + band.first_line))
        pb = int(self._photon(v, v_next, off + band.last_line))
        (head_a, head_b), ts = poses_for([pa, pb])
        age_a, age_b = self._age(frame, pa), self._age(frame, pb)
        self._fade(age_a, age_b, limits)
        for e in group:
            view = BandView(band, eye_pose(head_a, e), eye_pose(head_b, e), age_a if frame.grant else None, age_b if frame.grant else None)
            self.comps[e].composite_band(frame.textures[e], view, self.targets[e])
        self._samples[self._line_band == b] = ts

    # -- the refresh -------------------------------------------------------------------------------
    def _refresh(self) -> None:
        """One refresh of the one refresh loop (warp.refresh), then what the panel showed at every
        vsync up to it, recorded."""
        self._served_until = -1
        self._pose_read_ns = 0
        self._stale_seen = False
        self._polled = False           # the first wait of a refresh polls the clients at least once
        r = drive_blocking(self.loop.refresh(), self._wait_for)
        if r is None:                  # stopping
            return
        if self._stale_seen:
            self.counters["tracker_stale_refreshes"] += 1
        frame = r.frame
        if frame is None:
            kind = NONE
        else:
            kind = BLACK if self._black else (NEW if self._new else REWARP)
        grant = frame.grant if frame is not None else None
        fid = grant.frame_id if grant is not None else -1
        image = Image(kind, fid, self._samples.copy(), r.warp_end, grant.issued_ns if grant is not None else -1, self._faded)
        if r.band_late:
            late = np.asarray(r.band_late, bool)[self._line_band]
        else:
            late = np.full(SAMPLED_LINES, r.missed)
        cause = miss_cause(r.pred.wake_up_ns, r.wake, self._served_until, r.work, r.budget, self._pose_read_ns) if r.missed else -1
        own = {"predict_at": r.predict_at, "wake_target": r.pred.wake_up_ns, "wake": r.wake, "warp_start": r.warp_start,
               "warp_end": r.warp_end, "warp_work": r.work, "warped": fid, "pose_read": self._pose_read_ns,
               "served_until": self._served_until, "budget": r.budget,
               "late_bands": sum(1 << b for b, is_late in enumerate(r.band_late) if is_late)}
        if self.sink is not None and self.sink.needs_pixels:
            image.pixels = np.concatenate([t.read() for t in self.targets], axis=1)
        for n, shown, img, samples, why in self.panel.refresh(r.n, self.clock, image, late, cause):
            if self.opt.frames is not None and self.ring.count >= self.opt.frames:
                break          # --frames N: N vsyncs accounted for
            if img is image and shown == REPEAT and image.pixels is not None:     # some bands late
                img = dataclasses.replace(image, pixels=self._shown_pixels(image, r.band_late, self.panel.front))
            self._record(n, shown, img, samples, why, own if n == r.n else None, r.comp_time)
        if self.stream is not None:
            self._offer_pose_up(r)
        self._feasibility_check()
        if self.metrics is not None:
            if self.stream is not None:
                self.metrics.stream_counts(self.stream.counters)
            self.metrics.publish(r.comp_time, self._clients_now(), self.display.period_ns, self._feasible.feasible, self.counters)
        self._poll_tracker_events()

    def _shown_pixels(self, image: Image, band_late: tuple[bool, ...], before: Image | None) -> np.ndarray:
        """What the panel showed at a vsync whose late bands (``band_late``, scan order) were not
        ready at their scanout: ``image``'s pixels, with the late bands' lines those of the image
        on screen before (``before``; black when there was none)."""
        out = image.pixels.copy()
        w = self.spec.width_px
        for b, is_late in enumerate(band_late):
            if not is_late:
                continue
            group, _, band = self._bands[b]
            x, y, bw, bh = band.rect
            for e in group:
                region = (slice(y, y + bh), slice(e * w + x, e * w + x + bw))
                out[region] = before.pixels[region] if before is not None and before.pixels is not None else 0
        return out

    def _record(self, n: int, shown: int, img: Image, samples: np.ndarray, why: int, own: dict | None, comp_time: int) -> None:
        """The row of vsync ``n``: what the panel showed (``img`` drawn from pose ``samples`` per
        sampled line), and this refresh's own timestamps when the vsync is the one it targeted."""
        c = self.clock
        v, v_next = c.time(n), c.time(n + 1)
        photon_lines = self._photon(v, v_next, self._positions)
        p2p = np.where(samples >= 0, photon_lines - samples, 0)
        pf = int(self._photon(v, v_next, 0))
        pl = int(self._photon(v, v_next, self.display.timing.lines - 1))
        row = {
            "refresh": self.ring.count, "vsync": v, "shown": shown, "frame": img.frame, "pose_sample": int(samples[0]),
            "photon_first": pf, "photon_last": pl, "p2p_mean": int(p2p.mean()), "comp_time": comp_time, "miss_cause": why,
            "content_age": pf - img.issued if img.issued >= 0 else -1,
            "new": int(shown == NEW), "missed": int(shown == REPEAT), "faded": int(img.faded),
            "warp_start": -1, "warp_end": -1, "warp_work": -1, "warped": -1, "wake": -1, "wake_target": -1,
        }
        if own is not None:
            row.update(own)
        if self.sink is not None and self.sink.needs_pixels:   # what the panel showed at this vsync
            pixels = img.pixels if img.pixels is not None else np.zeros((self.spec.height_px, 2 * self.spec.width_px, 4), np.uint8)
            self.sink.write(self.ring.count, v, pixels)
        self.ring.add(row, p2p)
        if self.latency_test is not None:  # latency-tester hook, after: the refresh and its photon time at the patch
            self.latency_test.after_refresh(row, int(self._photon(v, v_next, self.latency_test.line)), img.done)
        if self.metrics is not None:
            self.metrics.refresh(row, p2p)

    def _feasibility_check(self) -> None:
        """Whether the warp fits (its recent p99 + the margin within the period, or the band slot
        with --continuous); said on one line at start-up and whenever it changes."""
        p = self._pacer()
        f = feasibility(p.work_ns, p.margin_ns, p.period_ns)
        prev = self._feasible
        self._feasible = f
        if prev is not None and prev.feasible == f.feasible:
            return
        self.counters["feasible"] = f.feasible
        self._log(self._feasibility_line(f))

    def _feasibility_line(self, f) -> str:
        what = "a band's warp" if self.opt.bands else "a refresh's warp"
        slot = f"the {f.slot_ns / 1e6:.2f} ms band slot (period / {self.opt.bands})" if self.opt.bands else f"the {f.slot_ns / 1e6:.2f} ms period"
        if f.feasible:
            return f"warpd: feasible: {what} takes {f.work_p99_ns / 1e6:.2f} ms (p99) + {f.margin_ns / 1e6:.2f} ms margin, within {slot}"
        w, h = self.spec.width_px, self.spec.height_px
        k = f.fit_scale ** 0.5
        size = f"{max(8, int(w * k) // 8 * 8)}x{max(8, int(h * k) // 8 * 8)} per eye"
        fits = f"fewer bands, {size}" if self.opt.bands else size
        return (f"warpd: infeasible: {what} takes {f.work_p99_ns / 1e6:.2f} ms (p99) + {f.margin_ns / 1e6:.2f} ms margin, "
                f"more than {slot} at {w}x{h}; every refresh will repeat; would fit: about {fits}, or a GPU")

    def _clients_now(self) -> int:
        """Client sessions connected now (HELLO said: a stats query is not a client)."""
        return sum(1 for s in self.sessions.values() if s.hello is not None)

    def _collect_in_slack(self) -> None:
        """Collect garbage now if the next wake-up is far enough away (see :meth:`run`)."""
        c = self.clock
        lead = self._pacer().lead_ns
        next_wake = c.next(self.now() + lead) - lead
        if next_wake - self.now() < GC_SLACK_NS:
            return
        full = self.ring.count % GC_FULL_EVERY == 0
        gc.collect(2 if full else 0)

    def _poll_tracker_events(self) -> None:
        src = getattr(self.tracker, "source", None)
        events = getattr(src, "events", None)
        if callable(events):
            for ev in events():
                counts = self.counters["tracker_events"]
                counts[ev.kind] = counts.get(ev.kind, 0) + 1
        if not self.counters["tracker_ended"] and not self.tracker.running:
            self.counters["tracker_ended"] = True
            self._pose_sample()  # picks up a source error, if that is why it ended
            self._log("warpd: the tracker's source ended; holding the last pose")

    def run(self) -> dict:
        """Serve until ``frames`` refreshes or :meth:`request_stop`; returns the stats (written to
        ``--stats-out`` too). Signals SIGINT/SIGTERM stop it cleanly."""
        old = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                old[sig] = signal.signal(sig, lambda num, _f: self.request_stop(signal.Signals(num).name))
            except ValueError:  # not the main thread (tests run the daemon in a thread)
                pass
        self.counters["scheduling"] = _realtime() if self.opt.realtime else "SCHED_OTHER (--realtime not asked)"
        switch = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)  # the tracker thread hands the GIL back sooner
        try:
            if self.sock is None:
                self.open()
            now = self.now()
            self.clock = self.display.clock().locked_to(now)
            self._calibrate()
            if self.opt.pattern:
                from warp.daemon.pattern import pattern_frame
                self.current = pattern_frame(self, self.opt.pattern)
            self.clock = self.display.clock().locked_to(self.now() + int(self.display.period_ns))
            self._log(f"warpd: serving {self.opt.socket_path} ({self.display.name}, {self.spec.width_px}x{self.spec.height_px} per eye, {float(self.display.refresh_hz):g} Hz, {self.opt.mode}{f', {self.opt.bands} bands' if self.opt.bands else ''})")
            # Python's cyclic garbage collector would pause the loop for milliseconds at moments of
            # its own choosing: the objects of the set-up are frozen out of it, and the young
            # generation is collected in each refresh's slack instead (a full collection every
            # GC_FULL_EVERY refreshes, also in the slack).
            gc.collect()
            gc.freeze()
            gc.disable()
            while self._stop is None:
                if self.opt.frames is not None and self.ring.count >= self.opt.frames:
                    self._stop = "frames"
                    break
                self._refresh()
                self._collect_in_slack()
            self.counters["stopped_by"] = self._stop
            # the stream thread counts on after the last refresh: stopped first, so the stats, the
            # file and a last publish of the metrics give the same counts
            self._end_stream()
            if self.metrics is not None and self.stream is not None and self._feasible is not None:
                self.metrics.stream_counts(self.stream.counters)
                self.metrics.publish(self._pacer().comp_time_ns, self._clients_now(), self.display.period_ns,
                                     self._feasible.feasible, self.counters)
            stats = self.stats()
            self.write_stats(stats)
            return stats
        finally:
            gc.enable()
            gc.unfreeze()
            sys.setswitchinterval(switch)
            for sig, h in old.items():
                signal.signal(sig, h)
            self.close()
