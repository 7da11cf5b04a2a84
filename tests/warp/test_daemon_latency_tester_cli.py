"""``warpd serve --latency-tester hid`` from the command line, in process: the hidapi factory is
the fake tester's, whose photodiode reads the daemon's ``shm:`` sink (each pixel lit from the
photon time of its scan position, worked out from the sink's vsync); bad options and a missing
tester are one line and exit 2."""

from __future__ import annotations

import json
import mmap
import os
import struct
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np
import pytest

import devices.latency_tester.driver as driver
from warp.cli import main
from warp.color import srgb_to_linear
from warp.daemon import load_display
from warp.daemon.latency_test import patch_geometry
from warp.scan import scanline_of

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "devices"))
from tester_fake import FakeTesterBus  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_daemon_latency_tester import _light_at  # noqa: E402

SETS = ["--set", "display.width_px=64", "--set", "display.height_px=72"]
HEADER = struct.Struct("<4sIIQq36x")


class ShmPhotodiode:
    """Reads /dev/shm/NAME as the daemon writes it; light at the patch at host time t. It watches
    the panel all the time, as a real photodiode does (:meth:`watch`: a thread polling every
    0.5 ms): the segment holds only the newest image, so a reader that looked only when the fake
    tester asked would forget what was shown between two looks (an image not yet lit at the patch
    then falls back to one seen long before: a calibration on white read as black)."""

    def __init__(self, name: str) -> None:
        self.path = Path("/dev/shm") / name
        self.display = load_display("dk2", SETS[1::2])
        spec = self.display.spec
        rects = patch_geometry(self.display, "middle")["rects"]
        scan = scanline_of(spec.width_px, spec.height_px, spec.scan_direction)
        self.pixels = [(e, r, self.display.eye_offset(e) + scan[r[1]:r[1] + r[3], r[0]:r[0] + r[2]].ravel()) for e, r in rects.items()]
        self.seq, self.frames, self.map = 0, [], None
        self.skipped = 0                                # images written between two polls, never seen
        self.lock = threading.Lock()
        self._stop = threading.Event()

    def watch(self) -> "ShmPhotodiode":
        def run():
            while not self._stop.wait(0.0005):
                with self.lock:
                    self._poll()
        threading.Thread(target=run, name="photodiode", daemon=True).start()
        return self

    def stop(self) -> None:
        self._stop.set()

    def _poll(self) -> None:
        if self.map is None:
            try:
                fd = os.open(self.path, os.O_RDONLY)
            except FileNotFoundError:
                return
            try:
                self.map = mmap.mmap(fd, 0, prot=mmap.PROT_READ)
            finally:
                os.close(fd)
        magic, w, h, seq, vsync = HEADER.unpack(self.map[:HEADER.size])
        if seq == self.seq or magic != b"M2PS":
            return
        img = np.frombuffer(self.map[HEADER.size:HEADER.size + w * h * 4], np.uint8).reshape(h, w, 4)
        if HEADER.unpack(self.map[:HEADER.size])[3] != seq:
            return                                      # torn: the next poll reads it
        self.skipped += max(0, seq - self.seq - 1)
        self.seq = seq
        ew = self.display.spec.width_px
        times, light = [], []
        for e, (x, y, rw, rh), pos in self.pixels:
            light.append(srgb_to_linear(img[y:y + rh, e * ew + x:e * ew + x + rw, 0].ravel() / 255.0))
            times.append(np.asarray(self.display.timing.photon_ns(vsync, vsync + int(round(self.display.period_ns)), pos), np.int64))
        self.frames = (self.frames + [(np.concatenate(times), np.concatenate(light))])[-64:]

    def __call__(self, t_ns):
        with self.lock:
            self._poll()
            return _light_at(self.frames, t_ns)



@pytest.fixture(autouse=True)
def _in_process_serve(serve_keeps_mesa_environment):
    """Every test here may run ``serve`` in this process."""


def _warpd(capsys, *argv):
    rc = main(["serve", *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_serve_with_a_tester_reports_beside_the_daemon_and_the_model(capsys, monkeypatch):
    name = f"m2p-tester-{os.getpid()}"
    photodiode = ShmPhotodiode(name).watch()
    bus = FakeTesterBus(photodiode, out_ns=400_000, in_ns=600_000)
    monkeypatch.setattr(driver, "_default_factory", bus.device)
    tmp = Path(tempfile.mkdtemp(prefix="m2p-tester-"))
    stats_path = tmp / "s.json"
    try:
        rc, out, err = _warpd(capsys, "--latency-tester", "hid", "--sink", f"shm:{name}", "--frames", "700", *SETS,
                              "--socket", str(tmp / "run" / "warpd.sock"), "--stats-out", str(stats_path))
    finally:
        photodiode.stop()
    assert rc == 0, err
    s = json.loads(stats_path.read_text())["latency_test"]
    assert s["error"] is None and len(s["tests"]) >= 1, (s["error"], s["state"], s["tester"], err)
    t = s["tests"][0]
    assert t["model"]["pipeline"] == "warpd" and t["model"]["at"] == "middle"
    d = t["daemon"]
    assert t["difference"]["measured_minus_daemon_ms"] == pytest.approx(t["measured_ms"] - d["decision_to_photon_ms"], abs=1e-3)
    assert t["difference"]["measured_minus_model_ms"] == pytest.approx(t["measured_ms"] - t["model"]["view_latency_ms"], abs=1e-3)
    # the tester's figure is the daemon's flip-to-photon plus the instrument's terms (inbound USB 0.6 ms,
    # the tick's quantisation), this host's delay in reading "test started" (the fake knows when it was
    # readable) and, on a loaded machine, late refreshes: never below the inbound trip. The exact
    # accounting, late refreshes included, is test_daemon_latency_tester's (its sink stamps each image).
    counted = [m for m in t["measurements"] if m["counted"]]
    host_delay = np.mean([m["round_trip_ms"] - (bus.started_at[m["command_id"]] - m["start_ns"]) / 1e6 for m in counted])
    assert t["difference"]["measured_minus_daemon_ms"] - host_delay >= 0.6, (t, host_delay)
    assert all(m["elapsed_ms"] >= 1 for m in counted)       # the firmware counts from the tick after arrival
    lines = [x for x in err.splitlines() if x.startswith("warpd: latency tester ")]
    assert len(lines) == len(s["tests"]) and "daemon" in lines[0] and "model warpd" in lines[0]


@pytest.mark.parametrize("argv, message", [
    (["--latency-tester", "usb"], "error: --latency-tester: expected hid or hid:PATH, got 'usb'"),
    (["--latency-tester", "hid", "--tester-at", "top"], "argument --tester-at: invalid choice"),
    (["--latency-tester", "hid", "--pipeline", "nope"], "error: --pipeline nope: nope: unknown pipeline"),
    (["--latency-tester", "hid"], "error: latency tester: cannot open (vendor 0x2833 product 0x0101)"),
])
def test_bad_options_and_no_tester_are_one_line(capsys, monkeypatch, argv, message):
    bus = FakeTesterBus()
    bus.unplug()
    monkeypatch.setattr(driver, "_default_factory", bus.device)
    from devices.errors import run_command

    rc = run_command(main, ["serve", *argv, *SETS, "--frames", "5"])
    err = capsys.readouterr().err
    assert rc == 2
    errors = [x for x in err.splitlines() if x.startswith("error:")]
    assert len(errors) == 1 and message in errors[0], err


def test_help_lines_fit_80_columns_with_an_example(capsys):
    with pytest.raises(SystemExit):
        main(["serve", "--help"])
    text = capsys.readouterr().out
    block = text[text.index("latency tester (docs/measure.md)"):]
    block = block[:block.index("\n\n")]
    assert all(len(x) <= 80 for x in block.splitlines())
    assert block.count("e.g.") == 4 and "warpd serve --latency-tester hid" in text
