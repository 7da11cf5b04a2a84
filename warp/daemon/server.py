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
from warp.daemon.records import SAMPLED_LINES, RecordRing, summary
from warp.daemon.clients import ClientFrame, ClientService
from warp.daemon.session import Session
from warp.daemon.wire import listen
from warp.errors import WarpError
from warp.eye import EyeBuffer
from warp.gpu import DisplayTarget
from warp.pacing import CALIBRATION_WARPS, VsyncClock, band_pacer, calibrated_work_ns, frame_pacer, band_calibration_ns, band_refresh
from warp.scan import bands as scan_bands

__all__ = ["Daemon", "ServeOptions", "IPD_M", "eye_pose"]

IPD_M = 0.064
"""Distance between the eyes, metres: eye poses are the head pose moved -IPD/2 (left) and
+IPD/2 (right) along the head's +X (the client library uses the same figure)."""

SPIN_NS = 500_000
"""The loop sleeps in select() until this long before a wake-up, then spins (busy-waits)."""
SWITCH_INTERVAL_S = 0.0005
"""Python's thread switch interval while serving (default 5 ms): how long the tracker's thread may
keep the interpreter lock when the refresh loop wants it back."""


POSE_READ = "snapshot"
"""How the loop reads the newest pose: ``snapshot``: the tracker's lock-free snapshot
(:meth:`devices.tracker.Tracker.snapshot`, extrapolated to the photon times on the loop's own
copy); ``history``: :meth:`~devices.tracker.Tracker.state` and the pose history's lookup, each
under a lock the tracker's thread takes too (the way before the snapshot, kept so
bench/warpd_daemon.py can compare the two in one run)."""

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
    tracker's, the metrics server's) one step below it: they share the interpreter lock with the
    loop, and one of them preempted by an ordinary process while it holds the lock would hold
    the loop up (priority inversion). Returns what the loop runs under."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(REALTIME_PRIORITY))
    except (OSError, AttributeError) as err:
        return f"SCHED_OTHER ({getattr(err, 'strerror', None) or 'no real-time scheduling'})"
    me = threading.get_native_id()
    for t in threading.enumerate():
        if t.native_id is not None and t.native_id != me:
            try:
                os.sched_setscheduler(t.native_id, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(REALTIME_PRIORITY - 1))
            except OSError:
                pass
    return f"SCHED_FIFO {REALTIME_PRIORITY}"


def eye_pose(head: Pose, eye: int) -> Pose:
    """World-from-eye pose of eye ``eye`` (0 left, 1 right) for a world-from-head pose."""
    dx = (-0.5 if eye == 0 else 0.5) * IPD_M
    x, y, z, w = head.orientation
    # R(q) (dx, 0, 0): the first column of the rotation matrix, times dx
    ox, oy, oz = dx * (1 - 2 * (y * y + z * z)), dx * 2 * (x * y + z * w), dx * 2 * (x * z - y * w)
    px, py, pz = head.position
    return Pose(head.orientation, (px + ox, py + oy, pz + oz))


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


class Daemon(ClientService):
    """The compositor daemon: ``run()`` serves until ``--frames`` refreshes or a signal."""

    def __init__(self, ctx, display: VirtualDisplay, tracker, options: ServeOptions, sink=None, head=None, metrics=None, clock=time.monotonic_ns,
                 latency_test=None) -> None:
        self.ctx, self.display, self.tracker, self.opt = ctx, display, tracker, options
        self.latency_test = latency_test   # warp.daemon.latency_test.TesterHook (--latency-tester) or None
        self.sink, self.head, self.metrics, self.now = sink, head, metrics, clock
        d = display
        self.spec = d.spec
        self.comps = [Compositor(ctx, d.spec, mode=options.mode) for _ in range(2)]
        self.targets = [DisplayTarget(ctx, d.spec.width_px, d.spec.height_px) for _ in range(2)]
        if options.bands and not 1 <= options.bands <= d.eye_lines:
            raise WarpError("--continuous", f"need 1..{d.eye_lines} bands (the scanlines of one eye), got {options.bands}")
        self.pacer = frame_pacer(d.period_ns, d.timing.delay_ns, options.margin_ns)
        if options.bands:
            self.band_pacer = band_pacer(d.period_ns, self._band_warps(), d.timing.delay_ns, options.margin_ns)
        self.ring = RecordRing(options.ring)
        self.counters = {"connections": 0, "clients_connected": 0, "clients_dropped": 0, "clients_left": 0, "tracker_errors": 0,
                         "tracker_error": None, "tracker_ended": False, "tracker_stale_refreshes": 0,
                         "tracker_events": {}, "errors": [], "stopped_by": None}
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
        self._snap = None                  # the tracker snapshot the current refresh's pose came from
        self._tracker_samples = 0
        self._positions = np.rint(np.linspace(0, d.timing.lines - 1, SAMPLED_LINES)).astype(np.int64)

    # -- lifecycle -------------------------------------------------------------------------------
    def _log(self, text: str) -> None:
        if self.opt.log is not None:
            self.opt.log(text)

    def request_stop(self, why: str) -> None:
        self._stop = why

    def open(self) -> None:
        self.sock = listen(self.opt.socket_path)
        self._sel.register(self.sock, selectors.EVENT_READ, None)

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
        for _ in range(CALIBRATION_WARPS):
            t0 = self.now()
            self._warp_all(frame, lambda times: ([IDENTITY] * len(times), 0), 0, self.clock.time(1), self.clock.time(2), measure_only=True)
            self.ctx.finish()
            times.append(self.now() - t0)
        self._spare.append(frame)
        work = calibrated_work_ns(times)
        if self.opt.bands:
            self.band_pacer.observe_work(band_calibration_ns(work, self._band_warps()))
        else:
            self.pacer.observe_work(work)
        self._log(f"warpd: calibrated: a refresh's warp takes {work / 1e6:.2f} ms ({100 * work / self.display.period_ns:.0f}% of the period); compositor time {self.pacer.comp_time_ns / 1e6:.2f} ms")

    def _pacer(self):
        """The pacer that wakes the loop: the band pacer with ``--continuous``, else the frame's."""
        return self.band_pacer if self.opt.bands else self.pacer

    def _band_warps(self) -> int:
        """Band warps a refresh with ``--continuous``: BANDS per eye, both eyes' on a sequential panel."""
        return self.opt.bands * (2 if self.display.eyes == "sequential" else 1)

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

    # -- statistics --------------------------------------------------------------------------------
    def stats(self, last: int | None = None) -> dict:
        c = dict(self.counters)
        c["clients"] = len(self.sessions)
        c["comp_time_ms"] = round(self._pacer().comp_time_ns / 1e6, 4)
        c["period_ms"] = round(self.display.period_ns / 1e6, 4)
        c["mode"] = self.opt.mode
        c["bands"] = self.opt.bands
        c["headset"] = self.display.name
        c["tracker_samples"] = self._tracker_samples
        c["size"] = [self.spec.width_px, self.spec.height_px]
        if self.latency_test is not None:
            c["latency_test"] = self.latency_test.stats(compact=last is not None)  # the wire's stats are small
        return summary(self.ring.rows(last), self.ring.lines(last), c)

    def write_stats(self) -> None:
        if self.opt.stats_out is None:
            return
        out = Path(self.opt.stats_out)
        csv_path = out.with_suffix(".csv")
        text, rows = json.dumps(self.stats(), indent=2) + "\n", self.ring.csv_text()
        atomic_write_many([(out, lambda f: f.write(text), False), (csv_path, lambda f: f.write(rows), False)], error=WarpError)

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
            if st.stale:
                self.counters["tracker_stale_refreshes"] += 1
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
        return [Pose(tuple(q[i].tolist()), tuple(p[i].tolist())) for i in range(len(times))]

    def _poses_for(self, times: list[int]) -> tuple[list[Pose], int]:
        """(head poses at ``times``, the time of the pose sample they come from)."""
        sample = self._pose_sample()
        return self._predicted_many(sample, times), sample[0]

    # -- the refresh ---------------------------------------------------------------------------------
    def _wait_until(self, t_ns: int) -> None:
        """Serve clients until ``spin_ns`` before ``t_ns`` (select in whole milliseconds, then a
        short sleep), then spin to it."""
        spin = self.opt.spin_ns
        while self._stop is None:
            left = t_ns - self.now()
            if left <= spin:
                break
            if left < spin + 1_000_000:
                # epoll's timeout is whole milliseconds, rounded up by Python: the last stretch is
                # a nanosleep (microsecond resolution; no timer slack under SCHED_FIFO)
                time.sleep((left - spin) * 1e-9)
                continue
            for key, _ in self._sel.select(timeout=((left - spin) // 1_000_000) * 1e-3):
                if key.data is None:
                    self._accept()
                else:
                    s = self.sessions.get(key.data)
                    if s is not None:
                        self._serve(s)
        while self.now() < t_ns:
            pass

    def _photon(self, v: int, v_next: int, positions):
        return self.display.timing.photon_ns(v, v_next, positions)

    def _eye_positions(self, eye: int) -> tuple[int, int]:
        off = self.display.eye_offset(eye)
        return off, off + self.display.eye_lines - 1

    def _age(self, frame: ClientFrame, photon_ns: int) -> int:
        return int(photon_ns - frame.grant.display_ns) if frame.grant is not None else 0

    def _layers_for(self, frame: ClientFrame, eye: int) -> list:
        return [q for vis, q in frame.quads if vis in (0, eye + 1)]

    def _warp_all(self, frame: ClientFrame, poses_for, n: int, v: int, v_next: int, measure_only: bool = False) -> dict:
        """Warp both eyes of ``frame`` for the refresh at ``v``; ``poses_for(times)`` gives (head
        poses, pose sample time) for photon times. Returns what was used per sampled line."""
        limits = self.comps[0].limits
        faded = False
        sample_of_line = np.zeros(SAMPLED_LINES, np.int64)
        for e in range(2):
            self.comps[e].layers = self._layers_for(frame, e)
        if not self.opt.bands:
            photons = [int(self._photon(v, v_next, pos)) for e in range(2) for pos in self._eye_positions(e)]
            heads, first_sample = poses_for(photons)   # one pose sample for the whole refresh
            for e in range(2):
                pa, pb = photons[2 * e], photons[2 * e + 1]
                head_a, head_b = heads[2 * e], heads[2 * e + 1]
                age_a, age_b = self._age(frame, pa), self._age(frame, pb)
                faded |= max(age_a, age_b) > limits.max_age_ns
                self.comps[e].composite(frame.textures[e], eye_pose(head_a, e), eye_pose(head_b, e), self.targets[e],
                                        age_ns=age_a if frame.grant else None, age_end_ns=age_b if frame.grant else None)
            sample_of_line[:] = first_sample
            return {"faded": faded, "samples": sample_of_line, "first_sample": first_sample, "missed_bands": 0}
        # continuous: bands in scan order across the panel, each drawing its eye(s) just in time
        for t in self.targets:
            t.clear()
        eyes_in_band = [(0, 1)] if self.display.eyes != "sequential" else [((0,) if self.display.eye_offset(0) == 0 else (1,)), ((1,) if self.display.eye_offset(0) == 0 else (0,))]
        bands = scan_bands(self.spec.width_px, self.spec.height_px, self.spec.scan_direction, self.opt.bands)
        missed_bands = work = 0
        first_sample = None
        for group in eyes_in_band:
            off = self.display.eye_offset(group[0])
            for band in bands:
                deadline = int(self.display.timing.scan_ns(v, v_next, off + band.first_line))
                if not measure_only:
                    self._wait_until(self.band_pacer.deadline(deadline))
                t0 = self.now()
                pa = int(self._photon(v, v_next, off + band.first_line))
                pb = int(self._photon(v, v_next, off + band.last_line))
                (head_a, head_b), ts = poses_for([pa, pb])
                first_sample = ts if first_sample is None else first_sample
                age_a, age_b = self._age(frame, pa), self._age(frame, pb)
                faded |= max(age_a, age_b) > limits.max_age_ns
                for e in group:
                    view = BandView(band, eye_pose(head_a, e), eye_pose(head_b, e), age_a if frame.grant else None, age_b if frame.grant else None)
                    self.comps[e].composite_band(frame.textures[e], view, self.targets[e])
                in_band = (self._positions >= off + band.first_line) & (self._positions <= off + band.last_line)
                sample_of_line[in_band] = ts
                if not measure_only:
                    self.ctx.finish()
                    end = self.now()
                    info = self.band_pacer.info(n, deadline, end, end - t0)
                    missed_bands += int(info.missed)
                    work += end - t0
        return {"faded": faded, "samples": sample_of_line, "first_sample": first_sample, "missed_bands": missed_bands, "work": work}

    def _refresh(self) -> None:
        c = self.clock
        if self.opt.bands:
            pred = band_refresh(self.band_pacer, self.now(), c, self.display.timing.vblank_ns)
        else:
            pred = self.pacer.predict(self.now(), c)
        v = pred.desired_present_ns
        n = c.index_at_or_after(v)
        v_next = c.time(n + 1)
        self._wait_until(pred.wake_up_ns)
        if self._stop is not None:
            return
        wake = self.now()
        new = False
        if self.pending is not None:
            self._recycle(self.current)
            self.current, self.pending = self.pending, None
            new = True
        frame = self.current

        warp_start = self.now()
        # latency-tester hook, before the warp: what the tester's patch shows (None: no patch)
        patch = self.latency_test.before_warp(warp_start) if self.latency_test is not None else None
        if frame is None:
            for t in self.targets:
                t.clear()
            sample = self._pose_sample()
            used = {"faded": False, "samples": np.full(SAMPLED_LINES, sample[0], np.int64), "first_sample": sample[0], "missed_bands": 0}
        else:
            used = self._warp_all(frame, self._poses_for, n, v, v_next)
        if patch is not None:
            self.latency_test.draw(self.targets, patch)
        self.ctx.finish()
        warp_end = self.now()
        if self.opt.bands:                       # continuous: the band pacer was told of each band
            missed = used["missed_bands"] > 0
        else:
            info = self.pacer.info(pred.frame_id, v, warp_end, warp_end - warp_start)
            missed = info.missed
        photon_lines = self._photon(v, v_next, self._positions)
        p2p = photon_lines - used["samples"]
        pf = int(self._photon(v, v_next, 0))
        pl = int(self._photon(v, v_next, self.display.timing.lines - 1))
        row = {
            "refresh": self.ring.count, "vsync": v, "wake_target": pred.wake_up_ns, "wake": wake,
            "pose_sample": used["first_sample"], "warp_start": warp_start, "warp_end": warp_end,
            "photon_first": pf, "photon_last": pl,
            "content_age": pf - frame.grant.issued_ns if frame is not None and frame.grant else -1,
            "frame": frame.grant.frame_id if frame is not None and frame.grant else -1,
            "new": int(new), "missed": int(missed), "faded": int(used["faded"]),
            "comp_time": self._pacer().comp_time_ns, "p2p_mean": int(p2p.mean()),
            "warp_work": used.get("work") or warp_end - warp_start,
        }
        self.ring.add(row, p2p)
        if self.latency_test is not None:  # latency-tester hook, after: the refresh and its photon time at the patch
            self.latency_test.after_refresh(row, int(self._photon(v, v_next, self.latency_test.line)))
        if self.metrics is not None:
            self.metrics.refresh(row, p2p)
        if self.sink is not None and self.sink.needs_pixels:
            self.sink.write(row["refresh"], v, np.concatenate([t.read() for t in self.targets], axis=1))
        self._poll_tracker_events()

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
            stats = self.stats()
            self.write_stats()
            return stats
        finally:
            gc.enable()
            gc.unfreeze()
            sys.setswitchinterval(switch)
            for sig, h in old.items():
                signal.signal(sig, h)
            self.close()
