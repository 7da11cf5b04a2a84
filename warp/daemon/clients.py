"""The daemon's side of its clients: accepting (uid check), reading and validating requests,
answering them (HELLO, WAIT_FRAME, LOCATE, ACQUIRE, RELEASE, END_FRAME, STATS_REQUEST, BYE), and
the client frames on the GPU. A client that breaks the protocol gets an ERROR and is dropped;
nothing it does reaches the refresh loop except through :attr:`pending` (the newest frame).

:class:`ClientService` is a base of :class:`warp.daemon.server.Daemon`, whose state it uses
(``ctx``, ``spec``, ``display``, ``clock``, ``pacer``, ``sessions``, ``counters``, ...).
"""

from __future__ import annotations

import json
import os
import selectors
from dataclasses import dataclass, field

import numpy as np

from devices.errors import M2PError
from devices.pose import IDENTITY, Pose
from warp import protocol as P
from warp.daemon.session import IMAGE_COUNT, FrameGrant, Session
from warp.daemon.wire import Connection, peer_credentials
from warp.eye import EyeBuffer, Fov, linear_depth_from_window
from warp.gpu import EyeTextures
from warp.pacing import CLIENT_TIME_SMOOTHING, client_frame, client_woke_ns

__all__ = ["ClientService", "ClientFrame"]


@dataclass
class ClientFrame:
    """A client frame on the GPU: textures per eye, render poses, its grant, its quads."""

    textures: list
    grant: FrameGrant | None = None
    session_id: int = -1
    depth: bool = False
    quads: list = field(default_factory=list)   # [(eyeVisibility, HeadLockedQuad)]
    stream: object = None                          # warp.stream.source.StreamedFrame of a streamed frame



class ClientService:
    """Request handling and client frames (see the module docstring)."""

    # -- clients -----------------------------------------------------------------------------------
    def _accept(self) -> None:
        while True:
            try:
                s, _ = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            s.setblocking(False)
            try:
                pid, uid, _gid = peer_credentials(s)
            except OSError:
                s.close()
                continue
            sid = self._next_session
            self._next_session += 1
            session = Session(Connection(s, f"client {sid} (pid {pid})"), sid, pid, uid)
            self.counters["connections"] += 1
            if uid != os.getuid():
                self._drop(session, P.ProtocolError(f"{session.peer}: uid", f"uid {uid} is not the daemon's ({os.getuid()})", "denied"))
                continue
            self.sessions[sid] = session
            self._sel.register(s, selectors.EVENT_READ, sid)

    def _drop(self, session: Session, err: M2PError | None, counted: bool = True) -> None:
        """Send ``err`` (if any) and close the client; its shared memory is unlinked."""
        if err is not None:
            code = P.ERROR_CODES.get(getattr(err, "code", "malformed"), 1)
            field_name = (err.where or "").rsplit(": ", 1)[-1][: P.MAX_NAME_BYTES]
            try:
                session.conn.send(P.Error(code, field_name, err.line()))
            except (ConnectionError, M2PError):
                pass
            if counted:
                self.counters["clients_dropped"] += 1
                errors = self.counters["errors"]
                if len(errors) < 20:
                    errors.append(err.line())
                if self.metrics is not None:
                    self.metrics.client_dropped()
        elif counted and session.hello is not None:
            self.counters["clients_left"] += 1
        if session.id in self.sessions:
            del self.sessions[session.id]
            try:
                self._sel.unregister(session.conn.sock)
            except (KeyError, ValueError):
                pass
        session.close()

    def _serve(self, session: Session) -> None:
        try:
            messages = session.conn.read_messages()
            for m in messages:
                self._handle(session, m)
                if session.id not in self.sessions:
                    return
        except M2PError as err:
            self._drop(session, err)
            return
        except ConnectionError:
            self._drop(session, None)
            return
        if session.conn.closed and session.id in self.sessions:
            self._drop(session, None)

    def _handle(self, s: Session, m: object) -> None:
        if isinstance(m, P.StatsRequest):
            s.conn.send(P.Stats(json.dumps(self.stats(last=int(round(1e9 / self.display.period_ns))))))
            return
        if isinstance(m, P.Bye):
            self._drop(s, None)
            return
        if s.hello is None:
            if not isinstance(m, P.Hello):
                raise P.ProtocolError(f"{s.peer}: {type(m).__name__}", "the first message must be HELLO (or STATS_REQUEST)", "state")
            self._hello(s, m)
            return
        if isinstance(m, P.Hello):
            raise P.ProtocolError(f"{s.peer}: HELLO", "sent twice", "state")
        if isinstance(m, P.WaitFrame):
            s.conn.send(self._wait_frame(s))
        elif isinstance(m, P.Locate):
            s.conn.send(self._locate(m.time))
        elif isinstance(m, P.Acquire):
            s.conn.send(P.ImageIndex(m.swapchain, s.acquire(m.swapchain)))
        elif isinstance(m, P.Release):
            s.release(m.swapchain, m.index)
            s.conn.send(P.Ok(int(P.MessageType.RELEASE)))
        elif isinstance(m, P.EndFrame):
            self._end_frame(s, m)
            s.conn.send(P.Ok(int(P.MessageType.END_FRAME)))
        else:
            raise P.ProtocolError(f"{s.peer}: {type(m).__name__}", "not a request a client may send")

    def _hello(self, s: Session, m: P.Hello) -> None:
        from warp.shm import SharedImages

        w, h = self.spec.width_px, self.spec.height_px
        s.hello, s.name = m, m.name
        self.counters["clients_connected"] += 1
        s.color = SharedImages.create("color", IMAGE_COUNT, (2, h, w, 4), "u1")
        if m.flags & P.HELLO_WANTS_DEPTH:
            s.depth = SharedImages.create("depth", IMAGE_COUNT, (2, h, w), "<f4")
        if m.flags & P.HELLO_WANTS_QUADS:
            s.quad = SharedImages.create("quad", IMAGE_COUNT, (m.quadHeight, m.quadWidth, 4), "u1")
        hz = self.display.refresh_hz
        fov = self.spec.fov
        s.conn.send(P.Welcome(s.id, w, h, hz.numerator, hz.denominator, (fov.left, fov.right, fov.up, fov.down) * 2,
                              P.SCAN_CODES[self.spec.scan_direction], IMAGE_COUNT, m.quadWidth, m.quadHeight,
                              s.color.name, s.depth.name if s.depth else "", s.quad.name if s.quad else ""))

    def _display_time(self, n: int) -> int:
        """OpenXR's predicted display time of refresh ``n``: the photon time of the panel's middle
        line (the middle of the interval the frame is shown in)."""
        c, t = self.clock, self.display.timing
        return int(t.photon_ns(c.time(n), c.time(n + 1), t.lines // 2))

    def _client_lead_ns(self) -> int:
        """How long before a refresh's vsync a client frame must be complete (ns): the frame
        pacer's lead (comp_time + margin); with ``--continuous`` the first band's warp starts the
        band pacer's lead before the first band's scanout, which follows the vertical blank."""
        if self.opt.bands:
            return self.band_pacer.lead_ns - self.display.timing.vblank_ns
        return self.pacer.lead_ns

    def _client_woke(self, grant: FrameGrant) -> int:
        """When the client's wait for ``grant`` returned (ns): the answer, or the ``wakeTime`` it
        was told to sleep until when that is later (the client library sleeps until it, as
        xrWaitFrame does). A client's work is timed from here to its END_FRAME (Monado's
        ``u_pacing_app`` times it from the wake-up too), not from the answer: the sleep it was
        asked for is not its work."""
        return client_woke_ns(grant.issued_ns, grant.wake_ns)

    def _wait_frame(self, s: Session) -> P.FrameTiming:
        now = self.now()
        c = self.clock
        n, wake = client_frame(now, c, self._client_lead_ns(), int(s.app_time_ns), self.opt.margin_ns, s.last_vsync_index)
        s.last_vsync_index = n
        fid = s.next_frame_id
        s.next_frame_id += 1
        grant = FrameGrant(fid, n, self._display_time(n), now, wake)
        s.grants[fid] = grant
        if len(s.grants) > 8:  # a client that never ends its frames keeps only the newest grants
            for k in sorted(s.grants)[:-8]:
                del s.grants[k]
        return P.FrameTiming(fid, grant.display_ns, int(round(c.period_ns)), wake, 1)

    def _locate(self, t_ns: int) -> P.Location:
        sample = self._pose_sample()
        pose = self._predicted(sample, t_ns)
        flags = P.LOCATION_ORIENTATION_VALID
        try:
            if self.tracker.state().stale:
                flags |= P.LOCATION_STALE
        except Exception:  # noqa: BLE001
            flags |= P.LOCATION_STALE
        return P.Location(t_ns, pose.orientation, pose.position, flags)

    # -- frames on the GPU -------------------------------------------------------------------------
    def _new_frame(self, depth: bool) -> ClientFrame:
        for i, f in enumerate(self._spare):
            if f.depth == depth:
                return self._spare.pop(i)
        w, h = self.spec.width_px, self.spec.height_px
        color = np.zeros((h, w, 4), np.uint8)
        d = np.ones((h, w), np.float32) if depth else None
        return ClientFrame([EyeTextures(self.ctx, EyeBuffer(color, IDENTITY, self.spec.fov, d)) for _ in range(2)], depth=depth)

    def _release_frame(self, f: ClientFrame) -> None:
        for t in f.textures:
            t.release()
        for _, q in f.quads:
            q.release()

    def _recycle(self, f: ClientFrame | None) -> None:
        if f is None:
            return
        for _, q in f.quads:
            q.release()
        f.quads = []
        f.stream = None
        self._spare.append(f)

    def _end_frame(self, s: Session, m: P.EndFrame) -> None:
        grant = s.grants.pop(m.frameId, None)
        if grant is None:
            raise P.ProtocolError(f"{s.peer}: END_FRAME.frameId", f"frame {m.frameId} was not given by WAIT_FRAME (or was ended already)", "state")
        proj = m.layers[0]
        s.check_ready(P.SWAPCHAIN_PROJECTION, proj.imageIndex, "END_FRAME.layers[0].imageIndex")
        quads = [q for q in m.layers[1:]]
        for i, q in enumerate(quads, start=1):
            s.check_ready(P.SWAPCHAIN_QUAD, q.imageIndex, f"END_FRAME.layers[{i}].imageIndex")
        if proj.depth and s.depth is None:
            raise P.ProtocolError(f"{s.peer}: END_FRAME.layers[0].flags", "depth given but the session has no depth plane (HELLO flags)", "state")
        if self.opt.mode != "rotation" and not proj.depth:
            raise P.ProtocolError(f"{s.peer}: END_FRAME.layers[0].flags", f"the daemon runs --mode {self.opt.mode}, which needs depth", "unsupported")
        frame = self._new_frame(proj.depth and self.opt.mode != "rotation")
        try:
            color = s.color.image(proj.imageIndex)  # a view onto the client's shared memory
            for e in range(2):
                v = proj.views[e]
                depth = None
                if frame.depth:
                    depth = linear_depth_from_window(s.depth.image(proj.imageIndex)[e], v.nearZ, v.farZ)
                frame.textures[e].update(EyeBuffer(color[e], Pose(v.orientation, v.position), Fov(*v.fov), depth))
            if quads:
                from warp.layers import HeadLockedQuad

                for q in quads:
                    img = np.array(s.quad.image(q.imageIndex))
                    frame.quads.append((q.eyeVisibility, HeadLockedQuad(self.ctx, img, center_m=q.position, size_m=q.size, orientation=q.orientation)))
        except M2PError as err:
            self._recycle(frame)
            raise P.ProtocolError(f"{s.peer}: END_FRAME", err.line()) from None
        except Exception:
            self._recycle(frame)
            raise
        s.consumed(P.SWAPCHAIN_PROJECTION, proj.imageIndex)
        for q in quads:
            s.consumed(P.SWAPCHAIN_QUAD, q.imageIndex)
        frame.grant, frame.session_id = grant, s.id
        now = self.now()
        took = max(0, now - self._client_woke(grant))
        k = CLIENT_TIME_SMOOTHING
        s.app_time_ns = took if s.frames_ended == 0 else (1 - k) * s.app_time_ns + k * took
        s.frames_ended += 1
        self._recycle(self.pending)
        self.pending = frame
