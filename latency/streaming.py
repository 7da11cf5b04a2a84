"""Streamed pipelines: the game renders on a server, a network carries the head pose up and the
video down, the client warps and scans out (docs/streaming.md; the article's "cloud gaming").

:class:`StreamModel` is the pipeline :class:`~latency.pipeline.Model` whose CPU and GPU stages are
the server's game, plus, per frame:

* the pose going up: a server read at ``t`` sees the newest pose that left the client at
  ``t - one_way`` (a draw of ``network.one_way_ms`` per read), i.e. the client's sensor read then;
* the server compositor (``server.warp``: ``timewarp`` samples the newest pose the server has
  when it starts, and that sample becomes the frame's view), in frame order;
* the encoder, whole frame or ``encoder.slices`` slices each leaving when done;
* the link down: each slice serialised at ``network.bandwidth_mbps`` one after the other, then
  ``network.one_way_ms`` (one draw per frame), in order; a lost slice (``network.loss``) is sent
  again a round trip plus its serialisation later (``retransmit``) or loses its frame (``skip``);
* the decoder, slice by slice in order;
* the client compositor once per refresh, ``client.lead_ms`` before the vsync, taking the newest
  decoded frame: ``client.warp = none`` shows it with the view it was rendered with; ``rotation``
  or ``depth`` re-warp it to the client's newest local sample, and a frame older than
  ``client.max_warp_ms`` at the refresh's first photon (its age: that photon time less the
  instant its view sample was measured) is held at the view it was rendered for, warped no
  further than the limit, or black (``client.on_stale``; :attr:`latency.records.WarpRecord.stale`).

Every stage computes its end from its drawn duration (no simpy process but the client's
compositor): the stages run in frame order, each a queue of one server. Times are int ns.

:class:`StreamTap` reads each measured chunk and gives the figures of a streamed run: ALVR's
statistics (``alvr``, the definitions of ALVR's ``statistics.rs``, server and client), what ALVR's
total leaves out up to the photons (``beyond_alvr``), and the counts (``stream``).
"""

from __future__ import annotations

from bisect import bisect_right
from collections import deque
from collections.abc import Generator
from typing import Any

import numpy as np
import simpy

from latency.config import PipelineConfig
from latency.pipeline import Model, _ModelShow, model_for, register_streamed
from latency.records import EventLog, FrameRecord, WarpRecord
from latency.sensor import Sensor
from warp.limits import WarpLimits
from warp.pacing import VsyncClock, late_warp_start_ns

__all__ = ["StreamModel", "model_for", "StreamTap", "unwarped_parts", "clamped_view_measured", "ALVR_KEYS", "STALE",
           "pipelined_ns", "limits_of"]

Proc = Generator[simpy.Event, Any, None]

#: ``client.on_stale`` -> the :attr:`~latency.records.WarpRecord.stale` code of a refresh it hit
STALE = {"hold": 1, "clamp": 2, "black": 3}

ALVR_KEYS = ("game_ms", "server_compositor_ms", "encoder_ms", "network_ms", "decode_ms", "decoder_queue_ms",
             "client_compositor_ms", "vsync_queue_ms", "total_pipeline_latency_ms")
"""ALVR's per-frame statistics, in its order (alvr/server_core/src/statistics.rs GraphStatistics)."""


def pipelined_ns(encode_ns: int, serialise_ns: int, decode_ns: int, one_way_ns: int, slices: int) -> int:
    """Closed form: from the end of the server compositor to the last slice decoded, for a frame
    whose encoder, link and decoder are free, cut into ``slices`` equal slices (each stage 1/N of
    the frame's time; a flow shop of identical jobs): one slice through every stage, then N - 1
    more slices at the pace of the slowest stage. ``slices = 1``: the sum of the stages."""
    e, x, d = encode_ns / slices, serialise_ns, decode_ns / slices      # serialise_ns is per slice
    return int(round(e + x + d + (slices - 1) * max(e, x, d) + one_way_ns))


class _Lead:
    """The lead the client has learned (int ns): when a refresh shows a new frame, photon time of
    the panel's middle line - the instant that frame's pose left the client, folded into a running
    mean (0.9 old + 0.1 new; the first one as it is): the daemon's rule (``warpd serve --source``,
    ``_offer_pose_up``). :meth:`at` gives the value at a past instant (a pose sent then was
    predicted with it)."""

    def __init__(self) -> None:
        self.times: list[int] = [-(1 << 62)]
        self.values: list[int] = [0]

    def learn(self, t_ns: int, lead_ns: int) -> None:
        old = self.values[-1]
        self.values.append(int(lead_ns) if len(self.values) == 1 else int(0.9 * old + 0.1 * lead_ns))
        self.times.append(int(t_ns))
        if len(self.times) > 8192:             # a pose is read within a second of leaving: keep the recent half
            del self.times[:4096], self.values[:4096]

    def at(self, t_ns: int) -> int:
        return self.values[max(bisect_right(self.times, t_ns) - 1, 0)]


class _Uplink:
    """The server's view of the client's sensor, read whenever the game asks (``server.pacing =
    "vsync"``): a read at ``t`` sees the sample the client read when the newest pose that has
    arrived left it, ``t - one_way`` (one draw per read), predicted (``client.pose_up``) to then
    plus the client's lead. Remembers each read's (sent, target) in ``reads`` for the frame."""

    def __init__(self, local: Sensor, one_way, lead: _Lead, predicted: bool) -> None:
        self.local, self._up, self.lead, self.predicted = local, one_way, lead, predicted
        self.reads: dict[int, tuple[int, int]] = {}

    def measured_at(self, read_ns: int) -> int:
        sent = read_ns - self._up.draw()
        self.reads[read_ns] = (sent, sent + self.lead.at(sent) if self.predicted else -1)
        return self.local.measured_at(sent)


class _PoseUplink:
    """The client's poses as they reach the server one by one (``server.pacing = "pose"``): the
    client posts one a refresh (:meth:`post`), each arriving one draw of ``network.one_way_ms`` later and
    never before the one ahead of it (the link keeps order); a read at ``t`` sees the newest that
    has arrived. :meth:`fresh` says whether one arrived that no frame has taken yet."""

    def __init__(self, env: simpy.Environment, one_way) -> None:
        self.env, self._up = env, one_way
        self._pending: deque[tuple[int, int, int, int]] = deque()   # (arrives, sent, measured, target), in order
        self._newest: tuple[int, int, int, int] | None = None
        self._taken: tuple[int, int, int, int] | None = None
        self._last_arrival = -(1 << 62)
        self.reads: dict[int, tuple[int, int]] = {}
        self.posted: simpy.Event | None = None      # fired by the next post (the server waiting on an empty link)

    def post(self, sent_ns: int, measured_ns: int, target_ns: int) -> None:
        arrives = self._last_arrival = max(sent_ns + self._up.draw(), self._last_arrival)
        self._pending.append((arrives, sent_ns, measured_ns, target_ns))
        if self.posted is not None and not self.posted.triggered:
            self.posted.succeed()

    def _arrive(self, t_ns: int) -> None:
        q = self._pending
        while q and q[0][0] <= t_ns:
            self._newest = q.popleft()

    def fresh(self, t_ns: int) -> bool:
        self._arrive(t_ns)
        return self._newest is not None and self._newest is not self._taken

    def next_arrival(self) -> int | None:
        return self._pending[0][0] if self._pending else None

    def take(self, t_ns: int) -> int:
        """The newest arrived pose for a new frame read at ``t_ns``: its measured instant."""
        self._taken = self._newest
        return self.measured_at(t_ns)

    def measured_at(self, read_ns: int) -> int:
        self._arrive(read_ns)
        _, sent, measured, target = self._newest
        self.reads[read_ns] = (sent, target)
        return measured


class StreamModel(Model):
    """One run of a streamed :class:`PipelineConfig` (see the module)."""

    def __init__(self, cfg: PipelineConfig, rng: np.random.Generator | None = None) -> None:
        assert cfg.stream is not None
        super().__init__(cfg, rng)
        s = cfg.stream
        rng_ = self.rng
        self.server_clock = VsyncClock(cfg.display.refresh_hz, s.phase_ns)   # paces the game (server.phase_ms)
        self.local = self.sensor                  # the client's own sensor
        self.lead = _Lead()
        self._predicted = s.pose_up == "predicted"
        if s.pacing == "pose":
            self.uplink: _Uplink | _PoseUplink = _PoseUplink(self.env, s.one_way.bind(rng_))
        else:
            self.uplink = _Uplink(self.local, s.one_way.bind(rng_), self.lead, self._predicted)
        self.sensor = self.uplink                 # what the server reads
        self._sc = s.server_compositor.bind(rng_)
        self._enc = s.encoder.bind(rng_)
        self._down = s.one_way.bind(rng_)
        self._dec = s.decoder.bind(rng_)
        self._ser = s.serialise_ns(cfg.display.refresh_hz)
        self._sc_free = self._enc_free = self._link_free = self._dec_free = self._arrived = 0
        self._decoded: deque[tuple[int, int]] = deque()     # (decoded at, frame id), in time order
        self._newest = -1                                   # newest frame the client has decoded
        self._shown_last = -1                               # the frame the client's last refresh showed

    # -- server ------------------------------------------------------------------------------
    def _main_thread(self) -> Proc:
        if self.cfg.stream.pacing != "pose":
            yield from super()._main_thread()
            return
        env, up, log = self.env, self.uplink, self.log
        draw_input, draw_sim = self._input.draw, self._sim.draw
        k = 0
        while True:
            while not up.fresh(env.now):
                t = up.next_arrival()
                if t is None:
                    up.posted = env.event()
                    yield up.posted
                    up.posted = None
                else:
                    yield env.timeout(t - env.now)
            f = FrameRecord(k)
            log.frames.append(f)
            f.cpu_start = f.action_read = f.view_read = f.input_start = t = env.now
            f.action_measured = f.view_measured = up.take(t)
            t += draw_input()
            f.input_end = f.sim_start = t
            t += draw_sim()
            f.sim_end = t
            yield from self._submit(f, t)
            if f.gpu_end < 0:                  # the server takes the next pose once this one is encoded
                ev = self._finish_wait[f.id] = env.event()
                yield ev
            if f.enc_end > env.now:
                yield env.timeout(f.enc_end - env.now)
            k += 1

    # -- server compositor, encoder, link, decoder ---------------------------------------------
    def _finished(self, f) -> None:
        """Frame ``f`` is done on the server's GPU: its path to the client's decoded frames."""
        s, up = self.cfg.stream, self.uplink
        f.view_sent, f.view_target = up.reads.get(f.view_read, (f.view_read, -1))
        for t in [t for t in up.reads if t <= f.view_read]:     # reads of this frame and older ones
            del up.reads[t]
        f.game_read, f.game_sent, f.game_measured = f.view_read, f.view_sent, f.view_measured
        t = f.sc_start = max(f.gpu_end, self._sc_free)
        if s.server_warp == "timewarp":                      # the frame now shows the newest pose the server has
            f.view_read, f.view_measured = t, up.measured_at(t)
            f.view_sent, f.view_target = up.reads.pop(t)
        t = f.sc_end = self._sc_free = t + self._sc.draw()
        n = s.slices
        enc = self._enc.draw()
        dec = self._dec.draw()
        down = self._down.draw()
        e0 = f.enc_start = max(t, self._enc_free)
        f.enc_end = self._enc_free = e0 + enc
        lost = False
        for i in range(n):
            done = e0 + enc * (i + 1) // n
            depart = max(done, self._link_free)
            self._link_free = depart + self._ser
            if i == 0:
                f.net_start = depart
            arrive = depart + self._ser + down
            while s.loss > 0 and self.rng.random() < s.loss:
                if s.on_loss == "skip":
                    lost = True
                    break
                f.retransmits += 1          # the client asks again (one way up), the slice is sent again
                arrive += self._down.draw() + self._ser + self._down.draw()
            arrive = self._arrived = max(arrive, self._arrived)   # the link delivers in order
            f.net_end = arrive
            if lost:
                continue
            d0 = max(arrive, self._dec_free)
            if i == 0:
                f.dec_start = d0
            self._dec_free = d0 + dec * (i + 1) // n - dec * i // n
        if lost:
            f.lost = 1
        else:
            f.dec_end = self._dec_free
            self._decoded.append((f.dec_end, f.id))
        ev = self._finish_wait.pop(f.id, None)
        if ev is not None:
            ev.succeed()

    # -- client compositor ---------------------------------------------------------------------
    def _late_warp(self) -> Proc:
        """The client compositor, once per refresh: woken ``client.lead_ms`` before the vsync, or
        by the daemon's pacer (``client.pacer = "adaptive"``); see :meth:`_client_warp`."""
        if self.cfg.warp.pacer == "adaptive":
            yield from self._paced_late_warp()
            return
        env, clock, lead = self.env, self.clock, self.cfg.warp.lead_ns
        n = 1
        while True:
            v = clock.time(n)
            t = late_warp_start_ns(v, lead)
            if t > env.now:
                yield env.timeout(t - env.now)
            self._client_warp(n, t, v, clock.time(n + 1), self._take(t))
            n += 1

    def _show(self) -> "_ClientShow":
        return _ClientShow(self)

    def _take(self, t: int) -> int:
        """The newest frame decoded by ``t`` (-1: none yet)."""
        decoded = self._decoded
        while decoded and decoded[0][0] <= t:
            self._newest = max(self._newest, decoded.popleft()[1])
        return self._newest

    def _client_warp(self, n: int, t: int, v: int, v_next: int, fid: int) -> int:
        """The refresh at ``v``'s warp from ``t`` of frame ``fid`` (-1: none), logged as one
        WarpRecord; returns its end. ``client.warp = none`` shows the frame with the view it was
        rendered with; ``rotation``/``depth`` re-warp it to the client's sample at ``t``, unless its
        warp age at the first photon (from its pose's predicted display time, or its sample:
        ``client.pose_up``) is past ``client.max_warp_ms``: then ``client.on_stale`` holds it at
        its own view, clamps it or blacks it (the record says which; it keeps the sample the warp
        read: :func:`clamped_view_measured` gives a clamped view's). A new frame teaches the
        client's lead; with ``server.pacing = "pose"`` the sample goes up when the warp ends."""
        s, log, timing = self.cfg.stream, self.log, self.cfg.timing
        w = t + self._warp.draw()
        sample = self.local.measured_at(t)
        stale = 0
        if fid < 0:
            rec = WarpRecord(n, 0, t, sample, t, w, v, -1, w <= v)
        else:
            f = log.frames[fid - log.frame_base]
            if fid != self._shown_last:
                self._shown_last = fid
                self.lead.learn(w, int(timing.photon_ns(v, v_next, timing.lines // 2)) - f.view_sent)
            if s.client_warp == "none":
                read, measured = f.view_sent, f.view_measured
            else:
                read, measured = t, sample
                base = f.view_target if self._predicted and f.view_target >= 0 else f.view_measured
                age = int(timing.photon_ns(v, v_next, 0)) - base
                if age > s.max_warp_ns:
                    stale = STALE[s.on_stale]
                    if stale == 1:              # hold: the frame stays at the view it was rendered for
                        read, measured = f.view_sent, f.view_measured
            rec = WarpRecord(n, 0, read, measured, t, w, v, fid, w <= v, stale)
        log.warps.append(rec)
        if s.pacing == "pose":
            self.uplink.post(w, sample, w + self.lead.at(w) if self._predicted else -1)
        return w


class _ClientShow(_ModelShow):
    """The streamed client's side of the daemon's refresh loop (``client.pacer = "adaptive"``)."""

    def take(self) -> int | None:
        fid = self.m._take(self.m.env.now)
        return fid if fid >= 0 else None

    def warp(self, frame, n: int, vsync_ns: int, next_vsync_ns: int) -> int:
        return self.m._client_warp(n, self.m.env.now, vsync_ns, next_vsync_ns, -1 if frame is None else frame)


register_streamed(StreamModel)


def clamped_view_measured(cfg: PipelineConfig, log: EventLog, warp: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """The instant the view of each warp (positions ``warp`` in ``log``) stands for, its sample
    ``measured`` (ns), except at a refresh clamped at ``client.max_warp_ms`` (stale code 2): its
    pose went only ``max / age`` of the way from the frame's view to the sample
    (:func:`warp.limits.limit_pose`), and its view's sample goes as far."""
    clamp = log.warp_array("stale")[warp] == STALE["clamp"]
    if not clamp.any():
        return measured
    s = cfg.stream
    f = log.warp_array("frame")[warp]
    vm = log.frame_array("view_measured")[f]
    base = vm
    if s.pose_up == "predicted":
        target = log.frame_array("view_target")[f]
        base = np.where(target >= 0, target, vm)
    r = log.warp_array("refresh")[warp]
    clock = VsyncClock(cfg.display.refresh_hz)
    age = np.maximum(cfg.timing.photon_ns(clock.times(r), clock.times(r + 1), 0).astype(np.int64) - base, 1)
    moved = vm + (measured - vm) * s.max_warp_ns // age
    return np.where(clamp, moved, measured)


def limits_of(s) -> WarpLimits:
    """The client compositor's warp-age limits of a :class:`~latency.config.StreamConfig`:
    ``client.max_warp_ms``; past it a clamp holds the image at full brightness, ``black``
    blacks it out at once (``hold`` never warps a stale frame, so its limit never acts)."""
    return WarpLimits(max_age_ns=s.max_warp_ns, fade_ns=0 if s.on_stale == "black" else 10**15)


def unwarped_parts(log: EventLog, warp: np.ndarray, frame: np.ndarray, segment: np.ndarray,
                   parts: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The stages of a streamed pipeline whose client does not warp (view = the frame's), from
    the frame's pose leaving the client to its image's scanout start; ``parts`` are the frame's
    stages up to the server GPU's end (:func:`latency.metrics._frame_stages`, indexed like
    ``frame``), ``cursor`` where they stop. The sensor, scanout and display are the caller's."""
    fa = log.frame_array
    out = dict(parts)
    cursor = out.pop("_cursor")
    out["uplink"] = fa("view_read")[frame] - fa("view_sent")[frame]
    out["server_compositor"] = fa("sc_end")[frame] - cursor
    out["encoder"] = fa("enc_end")[frame] - fa("sc_end")[frame]
    out["downlink"] = fa("net_end")[frame] - fa("enc_end")[frame]
    out["decoder"] = fa("dec_end")[frame] - fa("net_end")[frame]
    w_start, w_end = log.warp_array("start")[warp], log.warp_array("end")[warp]
    out["decoder_queue"] = w_start - fa("dec_end")[frame]
    out["warp"] = w_end - w_start
    out["wait"] = out["wait"] + (segment - w_end)
    return out


class StreamTap:
    """Reads each measured chunk of a streamed run (:func:`latency.metrics.run_budget`'s
    ``on_chunk``) and gives :meth:`result`: ALVR's statistics per frame shown (each frame at the
    first refresh that shows it), what ALVR's total leaves out, and the stream's counts."""

    def __init__(self, cfg: PipelineConfig) -> None:
        assert cfg.stream is not None
        self.cfg = cfg
        self.sums = dict.fromkeys(ALVR_KEYS, 0)
        self.extra = {"sensor_ms": 0, "scanout_ms": 0.0, "display_ms": 0}
        self.frames = 0
        self.prev: int | None = None       # the frame the previous refresh showed (absolute id)
        self.next_id: int | None = None    # the next frame id whose loss is counted
        self.sent = self.lost = self.retransmits = 0
        self.refreshes = 0
        self.stale = 0
        self.warp_ages: list[int] = []

    def chunk(self, b, frame_base: int, first_refresh: int) -> None:
        log, cfg = b.log, self.cfg
        fa, wa = log.frame_array, log.warp_array
        fr = b.frame[:, 0]
        w = b.warp[:, 0]
        ids = fr + frame_base
        prev = np.concatenate([[-1 if self.prev is None else self.prev], ids[:-1]])
        new = ids != prev
        self.prev = int(ids[-1])
        f, ww, vs = fr[new], w[new], b.vsync[new]
        w_start, w_end = wa("start")[ww], wa("end")[ww]
        gpu_end, sc_end, enc_end = fa("gpu_end")[f], fa("sc_end")[f], fa("enc_end")[f]
        net_end, dec_end = fa("net_end")[f], fa("dec_end")[f]
        game = gpu_end - fa("game_read")[f]
        total = vs - fa("game_sent")[f]
        parts = {"game_ms": game, "server_compositor_ms": sc_end - gpu_end, "encoder_ms": enc_end - sc_end,
                 "decode_ms": dec_end - net_end, "decoder_queue_ms": w_start - dec_end,
                 "client_compositor_ms": w_end - w_start, "vsync_queue_ms": vs - w_end}
        # ALVR cannot time the network: it is what is left of the total (saturating at zero)
        parts["network_ms"] = np.maximum(total - sum(parts.values()), 0)
        parts["total_pipeline_latency_ms"] = total
        for k, x in parts.items():
            self.sums[k] += int(x.sum())
        self.extra["sensor_ms"] += int((fa("game_sent")[f] - fa("game_measured")[f]).sum())
        delay = cfg.timing.delay_ns
        self.extra["scanout_ms"] += float((b.photon[new] - delay - vs[:, None]).mean(axis=1).sum())
        self.extra["display_ms"] += delay * int(new.sum())
        self.frames += int(new.sum())
        # every frame the server finished up to the newest shown, each counted once
        top = int(ids.max())
        lo = int(ids.min()) if self.next_id is None else self.next_id
        if top >= lo:
            sel = np.arange(lo, top + 1) - frame_base
            done = fa("gpu_end")[sel] >= 0
            self.sent += int(done.sum())
            self.lost += int(fa("lost")[sel][done].sum())
            self.retransmits += int(fa("retransmits")[sel][done].sum())
            self.next_id = top + 1
        # the client compositor's record of each measured refresh (a held refresh's included)
        ref = wa("refresh")
        rows = (ref >= first_refresh) & (ref < first_refresh + len(fr))
        self.refreshes += int(rows.sum())
        self.stale += int((wa("stale")[rows] > 0).sum())

    def result(self) -> dict[str, Any]:
        s, n = self.cfg.stream, max(self.frames, 1)
        alvr = {k: round(self.sums[k] / n / 1e6, 4) for k in ALVR_KEYS}
        extra = {k: round(v / n / 1e6, 4) for k, v in self.extra.items()}
        extra["photon_latency_ms"] = round((self.sums["total_pipeline_latency_ms"] + self.extra["sensor_ms"]
                                            + self.extra["scanout_ms"] + self.extra["display_ms"]) / n / 1e6, 4)
        share = self.stale / self.refreshes if self.refreshes else 0.0
        return {
            "alvr": alvr,
            "beyond_alvr": extra,
            "stream": {"server_warp": s.server_warp, "client_warp": s.client_warp, "slices": s.slices,
                       "frames_sent": self.sent, "frames_lost": self.lost, "slices_retransmitted": self.retransmits,
                       "frames_shown": self.frames, "refreshes": self.refreshes,
                       "max_warp_ms": round(s.max_warp_ns / 1e6, 4), "on_stale": s.on_stale,
                       "stale_refreshes": self.stale, "stale_share": round(share, 6)},
        }
