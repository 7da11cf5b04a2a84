"""Continuous mode with late bands: the sink gets what the panel showed. A refresh some of whose
bands' warps ended after their scanout began is a ``repeat`` in the records, which say which bands
(``late_bands``), and the sink's image of that vsync has those bands' lines of the image on screen
before (the previous vsync's image, when that one was shown in full and on time). The second band
is made late every few refreshes; the machine's load makes others late too. The control: a daemon
that hands the sink the warp's own image."""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import numpy as np

from warp.client import WarpClient
from warp.daemon.records import NEW, REPEAT, REWARP

sys.path.insert(0, str(Path(__file__).resolve().parent))
from daemon_helpers import InProcessDaemon, submit_frames  # noqa: E402

SETS = ["display.width_px=32", "display.height_px=36", "display.refresh_hz=15"]   # slack for a loaded machine
LATE_EVERY = 3


class _Capture:
    """A sink that keeps every vsync's image (the sink protocol of warp/sinks.py)."""

    needs_pixels = True

    def __init__(self) -> None:
        self.images: dict[int, np.ndarray] = {}

    def write(self, refresh: int, vsync_ns: int, image: np.ndarray) -> None:
        self.images[refresh] = np.array(image, copy=True)

    def close(self) -> None:
        pass


def _prepare(sink: _Capture, control: bool):
    """Every LATE_EVERY-th refresh's second band (with a client frame) ends 2 ms after its
    deadline (a sleep after the GPU is done): known late bands."""
    def prepare(d):
        d.sink = sink
        warp = d._warp_band
        count = {"k": 0}

        def band(frame, b, deadline, n, v, v_next):
            end = warp(frame, b, deadline, n, v, v_next)
            if b == 1:
                count["k"] += 1
                if count["k"] % LATE_EVERY == 0 and frame is not None:
                    time.sleep(max(0, deadline + 2_000_000 - d.now()) / 1e9)
                    return d.now()
            return end

        d._warp_band = band
        d.loop.show.warp_band = band
        if control:
            d._shown_pixels = lambda image, band_late, before: image.pixels
    return prepare


def _run(tmp_path, control: bool):
    sink = _Capture()
    d = InProcessDaemon(tmp_path, frames=45, sets=SETS, bands=2, prepare=_prepare(sink, control)).start()
    stop = threading.Event()

    def client() -> None:
        try:
            with WarpClient.connect(d.sock, name="fills") as c:
                k = 0
                while not stop.is_set():
                    submit_frames(c, 1, fill=40 + 50 * (k % 4))     # each frame a different grey
                    k += 1
        except Exception:  # noqa: BLE001 - the daemon stopping ends the client
            pass

    t = threading.Thread(target=client, daemon=True)
    t.start()
    try:
        d.join()
    finally:
        stop.set()
        t.join(10)
    return d, sink


def _late_band_rows(d, sink):
    """(vsync row, the pixel regions of its late bands) of each refresh that had some but not all
    of its bands late (the records' ``late_bands``) and follows a vsync shown in full and on time."""
    r = d.daemon.ring.rows()
    w = d.display.spec.width_px
    regions = []
    for group, _, band in d.daemon._bands:
        x, y, bw, bh = band.rect
        regions.append([(slice(y, y + bh), slice(e * w + x, e * w + x + bw)) for e in group])
    out = []
    for i in range(1, len(r)):
        mask = int(r["late_bands"][i])
        if r["shown"][i] == REPEAT and 0 < mask < (1 << len(regions)) - 1 and r["shown"][i - 1] in (NEW, REWARP) \
                and r["refresh"][i] in sink.images and r["refresh"][i - 1] in sink.images:
            out.append((i, [reg for b, regs in enumerate(regions) if mask >> b & 1 for reg in regs]))
    return r, out


def _check(d, sink) -> int:
    r, rows = _late_band_rows(d, sink)
    assert rows, "no refresh with some of its bands late: nothing was checked"
    for i, late in rows:
        now, before = sink.images[int(r["refresh"][i])], sink.images[int(r["refresh"][i - 1])]
        for region in late:                # a late band: what was on screen before
            np.testing.assert_array_equal(now[region], before[region])
    return len(rows)


def test_late_bands_show_the_previous_image_in_the_sink(tmp_path):
    d, sink = _run(tmp_path, control=False)
    assert _check(d, sink) >= 1


def test_control_the_warps_own_image_fails_it(tmp_path):
    d, sink = _run(tmp_path, control=True)
    r, rows = _late_band_rows(d, sink)
    # a refresh whose new frame differs from the one before: the late band's lines then change
    changed = [x for x in rows if r["frame"][x[0]] != r["frame"][x[0] - 1]]
    assert changed, "no late band under a new frame: the control has nothing to show"
    try:
        _check(d, sink)
    except AssertionError:
        return
    raise AssertionError("the check passed on the warp's own image")
