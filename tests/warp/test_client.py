"""The client library against a real daemon: what the display shows is checked against closed
forms (identity warp = the client's own image; a known render-pose yaw = a known pixel shift),
frames reach the compositor without their pixels crossing the socket, depth and quads work."""

import math
import secrets
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from devices.pose import Pose
from warp.client import View, WarpClient, eye_views, window_depth
from warp.eye import linear_depth_from_window
from warp.protocol import QuadLayer
from warp.sinks import SHM_SINK_HEADER

sys.path.insert(0, str(Path(__file__).resolve().parent))
from daemon_helpers import ServeProcess  # noqa: E402

STILL = ["--tracker", "synthetic:yaw_deg=0,rate_hz=200", "--predict", "none"]


def _stripes(h, w):
    img = np.zeros((h, w, 4), np.uint8)
    img[..., 3] = 255
    img[..., 0] = 40
    img[:, w // 2 - 1: w // 2 + 1, 1] = 255   # a 2-px vertical green line through the centre
    return img


def _shown(name: str, w2: int, h: int, after_seq: int = 0, timeout_s: float = 20.0) -> tuple[int, np.ndarray]:
    """The newest displayed image from the shm sink (both eyes side by side)."""
    path = Path("/dev/shm") / name
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        data = path.read_bytes()
        magic, width, height, seq, vsync = SHM_SINK_HEADER.unpack(data[: SHM_SINK_HEADER.size])
        if magic == b"M2PS" and seq > after_seq:
            img = np.frombuffer(data[SHM_SINK_HEADER.size:], np.uint8).reshape(height, width, 4)
            return seq, img
        time.sleep(0.02)
    raise AssertionError("no image in the shm sink")


def _shown_unfaded(c: WarpClient, name: str, w: int, h: int, seq: int, img: np.ndarray, views_for=None,
                   attempts: int = 20) -> tuple[int, np.ndarray]:
    """Submit ``img`` to both eyes and return a refresh after the last frame that shows it unfaded.

    Under load the refresh two after the last frame can come past the warp-age limit (40 ms), and
    the daemon fades the image towards black (warp.limits): such a refresh (its brightest pixel
    dimmer than the image's; the fade ramps along the scan, so along some rows or columns) says
    nothing about the warp, so the frames are sent again."""
    red = int(img[..., 0].max()) - 2                      # the stripes' red is the same everywhere
    for _ in range(attempts):
        _submit(c, (img, img), views_for)
        seq, shown = _shown(name, 2 * w, h, seq)
        seq, shown = _shown(name, 2 * w, h, seq + 2)      # a refresh after the last frame
        # every row and every column of each eye (but an eighth of it at its sides, where a
        # render turned 5 degrees leaves up to 6 pixels of 64 outside the client's image) as red
        # as the image somewhere
        m = w // 8
        eyes = [shown[:, e * w + m:(e + 1) * w - m, 0].astype(int) for e in range(2)]
        if all(min(r.max(axis=0).min(), r.max(axis=1).min()) >= red for r in eyes):
            return seq, shown
    raise AssertionError(f"every one of {attempts} refreshes after the frames was faded")


def _submit(c: WarpClient, eyes, views_for=None, count=5, **end_kw):
    for _ in range(count):
        state = c.wait_frame()
        head = c.locate(state.predictedDisplayTime)
        views = views_for(head) if views_for else eye_views(head, c.fov)
        i = c.acquire()
        for e in range(2):
            c.color(i)[e] = eyes[e]
        c.release(i)
        c.end_frame(state, i, views, **end_kw)


def _centre_line_column(row: np.ndarray) -> float:
    g = row[:, 1].astype(float) - row[:, 0].astype(float)
    g = np.clip(g, 0, None)
    return float((g * np.arange(len(g))).sum() / g.sum())


def test_identity_warp_shows_the_clients_image_and_a_yaw_shifts_it(tmp_path):
    name = f"m2p-test-{secrets.token_hex(4)}"
    d = ServeProcess(tmp_path, *STILL, "--sink", f"shm:{name}").wait_ready()
    try:
        with WarpClient.connect(d.sock) as c:
            w, h = c.width, c.height
            img = _stripes(h, w)
            seq, shown = _shown_unfaded(c, name, w, h, 0, img)
            for e in range(2):
                np.testing.assert_allclose(shown[:, e * w:(e + 1) * w, :3].astype(int), img[..., :3].astype(int), atol=2)
            # the client says it rendered with the head turned 5 degrees left (+Y): what was straight
            # ahead of that camera lies 5 degrees left of the straight head, so the display must
            # show the centre line f * tan(5 deg) pixels left of the optical axis
            yaw = math.radians(5.0)

            def turned(head):
                q = (0.0, math.sin(yaw / 2), 0.0, math.cos(yaw / 2))
                return tuple(View(Pose(q, v.pose.position), v.fov) for v in eye_views(head, c.fov))

            seq, shown = _shown_unfaded(c, name, w, h, seq, img, turned)
            fov = c.fov[0]
            focal_px = w / (math.tan(fov.right) - math.tan(fov.left))
            centre = (-math.tan(fov.left)) * focal_px - 0.5   # the optical axis, in pixel indices
            expect = centre - focal_px * math.tan(yaw)
            got = _centre_line_column(shown[h // 2, :w].astype(int))
            assert got == pytest.approx(expect, abs=0.75)
            assert abs(got - _centre_line_column(img[h // 2].astype(int))) > 2  # negative control: it did move (2.6 px)
    finally:
        d.stop()


class _CountingSocket:
    def __init__(self, sock):
        self._s, self.sent = sock, 0

    def sendall(self, data):
        self.sent += len(data)
        return self._s.sendall(data)

    def __getattr__(self, k):
        return getattr(self._s, k)


def test_frames_reach_the_compositor_without_a_copy_on_the_socket(tmp_path):
    d = ServeProcess(tmp_path).wait_ready()
    try:
        with WarpClient.connect(d.sock) as c:
            counting = _CountingSocket(c.sock)
            c.sock = counting
            img = _stripes(c.height, c.width)
            _submit(c, (img, img), count=10)
            image_bytes = 2 * c.width * c.height * 4
            assert counting.sent / 10 < 600 < image_bytes / 10
            # the client's image view IS the daemon's shared memory: the segment file holds it
            i = c.acquire()
            c.color(i)[...] = 77
            raw = (Path("/dev/shm") / c.welcome.colorName).read_bytes()
            offset = i * image_bytes
            assert set(raw[offset:offset + image_bytes]) == {77}
            assert np.shares_memory(c.color(i), c.color(i)) and c.color(i).base is not None
            c.release(i)
    finally:
        d.stop()
    assert (d.records()["frame"] >= 0).any()          # the frames were shown (new, or late: repeats)


def test_window_depth_is_the_inverse_of_the_daemons_conversion():
    z = np.array([0.05, 0.1, 1.0, 3.3, 50.0, 100.0])
    np.testing.assert_allclose(linear_depth_from_window(window_depth(z, 0.05, 100.0), 0.05, 100.0), z, rtol=1e-4)  # float32 window depth


def test_depth_frames_and_head_locked_quads(tmp_path):
    name = f"m2p-test-{secrets.token_hex(4)}"
    d = ServeProcess(tmp_path, *STILL, "--mode", "reverse-depth", "--sink", f"shm:{name}").wait_ready()
    try:
        with WarpClient.connect(d.sock, depth=True, quad_size=(8, 8)) as c:
            w, h = c.width, c.height
            img = _stripes(h, w)
            for _ in range(5):
                state = c.wait_frame()
                views = eye_views(c.locate(state.predictedDisplayTime), c.fov)
                i = c.acquire()
                c.color(i)[...] = img
                c.depth(i)[...] = window_depth(np.full((h, w), 2.0), 0.05, 100.0)
                c.release(i)
                q = c.acquire(1)
                c.quad_image(q)[...] = (255, 0, 255, 255)      # an opaque magenta quad
                c.release(q, 1)
                quad = QuadLayer(q, (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, -1.0), (0.2, 0.2), 1)   # left eye only
                c.end_frame(state, i, views, depth=(0.05, 100.0), quads=(quad,))
            seq, shown = _shown(name, 2 * w, h)
            seq, shown = _shown(name, 2 * w, h, seq + 2)
            left, right = shown[:, :w], shown[:, w:]
            magenta = lambda im: int(((im[..., 0] > 200) & (im[..., 1] < 60) & (im[..., 2] > 200)).sum())  # noqa: E731
            assert magenta(left[h // 2 - 3:h // 2 + 3, w // 2 - 3:w // 2 + 3]) == 36
            assert magenta(right) == 0
    finally:
        d.stop()
    s = d.stats()
    # frames were shown (under load each may have been late, and shown as a repeat of it)
    assert (d.records()["frame"] >= 0).any() and s["clients_dropped"] == 0


def test_a_depth_mode_refuses_frames_without_depth(tmp_path):
    from warp.client import ClientError

    d = ServeProcess(tmp_path, "--mode", "forward-depth").wait_ready()
    try:
        with WarpClient.connect(d.sock) as c:
            img = _stripes(c.height, c.width)
            with pytest.raises(ClientError, match="needs depth"):
                _submit(c, (img, img), count=1)
    finally:
        d.stop()
    assert d.stats()["clients_dropped"] == 1
