"""The daemon's /metrics (Prometheus text, parsed by prometheus-client's own parser) and its live
frame-timing page, loaded in a real headless browser (Playwright driving Debian's chromium,
installed by `make setup`), with a screenshot checked for a drawn graph."""

import io
import re
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from warp.client import WarpClient

sys.path.insert(0, str(Path(__file__).resolve().parent))
from daemon_helpers import ServeProcess, submit_frames  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-dev-shm-usage", "--no-first-run", "--disable-extensions"]


def _metrics_url(d: ServeProcess) -> str:
    end = time.monotonic() + 60
    while time.monotonic() < end:
        line = d.proc.stderr.readline()
        m = re.search(r"metrics on (http://[\d.]+:\d+)/", line)
        if m:
            return m.group(1)
        if not line and d.proc.poll() is not None:
            break
    raise AssertionError("the daemon did not say where its metrics are")


@pytest.fixture()
def daemon_with_metrics(tmp_path):
    d = ServeProcess(tmp_path, "--metrics", "127.0.0.1:0")
    url = _metrics_url(d)
    d.wait_ready()
    stop = threading.Event()

    def client():
        try:
            with WarpClient.connect(d.sock) as c:
                k = 0
                while not stop.is_set():
                    submit_frames(c, 1)
                    k += 1
                    if k % 20 == 0:
                        time.sleep(0.06)  # a stall: the graph shows re-warps
        except Exception:  # noqa: BLE001 - the daemon stops first
            pass

    t = threading.Thread(target=client, daemon=True)
    t.start()
    time.sleep(1.5)
    yield d, url
    stop.set()
    d.stop()
    t.join(10)


def test_metrics_are_prometheus_text(daemon_with_metrics):
    from prometheus_client.parser import text_string_to_metric_families

    d, url = daemon_with_metrics
    with urllib.request.urlopen(url + "/metrics", timeout=10) as r:
        assert r.headers["Content-Type"].startswith("text/plain")
        text = r.read().decode()
    families = {f.name: f for f in text_string_to_metric_families(text)}
    for name in ("warpd_refreshes", "warpd_missed", "warpd_new_frames", "warpd_rewarped", "warpd_clients_dropped"):
        assert families[name].type == "counter"
    for name in ("warpd_warp_seconds", "warpd_wake_jitter_seconds", "warpd_pose_to_photon_seconds"):
        assert families[name].type == "histogram"
    refreshes = next(s.value for s in families["warpd_refreshes"].samples if s.name == "warpd_refreshes_total")
    count = next(s.value for s in families["warpd_warp_seconds"].samples if s.name == "warpd_warp_seconds_count")
    assert refreshes > 50 and 0 < count <= refreshes      # warps that drew a client frame (idle clears are not warp times)
    with urllib.request.urlopen(url + "/frames.json", timeout=10) as r:
        assert b'"frames"' in r.read()


def _graph_pixels(png: bytes) -> dict[str, int]:
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    def near(rgb, tol=40):
        return int((np.abs(img - np.array(rgb)).sum(axis=2) < tol).sum())
    return {"new": near((0x3C, 0xB3, 0x71)), "rewarped": near((0xE0, 0xA0, 0x30)), "budget": near((0x6F, 0xA8, 0xFF)), "p2p": near((0xD0, 0x70, 0xFF))}


def test_live_page_draws_the_frame_timing_graph(daemon_with_metrics, tmp_path):
    from playwright.sync_api import sync_playwright

    d, url = daemon_with_metrics
    assert Path(CHROMIUM).exists(), "Debian's chromium is missing: run `make setup` (it installs the apt package chromium)"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 960, "height": 480})
            page.goto(url + "/", timeout=30_000)
            page.wait_for_function("document.getElementById('summary').textContent.includes('refreshes:')", timeout=30_000)
            text = page.inner_text("#summary")
            canvas = page.locator("#graph").screenshot()
            blank = browser.new_page(viewport={"width": 960, "height": 480})
            blank.set_content("<canvas id='graph' width='900' height='320' style='background:#1b1b1b'></canvas>")
            control = blank.locator("#graph").screenshot()
        finally:
            browser.close()
    (tmp_path / "graph.png").write_bytes(canvas)
    assert re.search(r"\d+ refreshes: \d+ new, \d+ re-warped, \d+ missed", text)
    drawn, empty = _graph_pixels(canvas), _graph_pixels(control)
    assert drawn["new"] > 200 and drawn["budget"] > 100 and drawn["p2p"] > 100, drawn
    assert max(empty.values()) == 0, "negative control: an empty canvas has none of the graph's colours"
