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
    client = {"frames": 0, "error": None}

    def run_client():
        try:
            with WarpClient.connect(d.sock) as c:
                while not stop.is_set():
                    client["frames"] += submit_frames(c, 1)
                    if client["frames"] % 20 == 0:
                        time.sleep(0.06)  # a stall: the graph shows re-warps
        except Exception as err:  # noqa: BLE001 - kept, and failed on below
            client["error"] = err

    t = threading.Thread(target=run_client, daemon=True)
    t.start()
    time.sleep(1.5)
    yield d, url, client
    stop.set()
    t.join(30)                       # the client leaves before the daemon stops: no error expected
    d.stop()
    assert not t.is_alive(), "the client did not leave"
    assert client["error"] is None, f"the client failed: {client['error']!r}"
    assert client["frames"] > 0


def test_metrics_are_prometheus_text(daemon_with_metrics):
    from prometheus_client.parser import text_string_to_metric_families

    d, url, client = daemon_with_metrics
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
    new_frames = next(s.value for s in families["warpd_new_frames"].samples if s.name == "warpd_new_frames_total")
    assert client["frames"] > 0 and 0 < new_frames <= client["frames"]     # the metrics saw the client's frames
    with urllib.request.urlopen(url + "/frames.json", timeout=10) as r:
        assert b'"frames"' in r.read()


def _graph_pixels(png: bytes) -> dict[str, int]:
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    def near(rgb, tol=40):
        return int((np.abs(img - np.array(rgb)).sum(axis=2) < tol).sum())
    return {"new": near((0x3C, 0xB3, 0x71)), "rewarped": near((0xE0, 0xA0, 0x30)), "budget": near((0x6F, 0xA8, 0xFF)), "p2p": near((0xD0, 0x70, 0xFF))}


def test_live_page_draws_the_frame_timing_graph(daemon_with_metrics, tmp_path):
    from playwright.sync_api import sync_playwright

    d, url, client = daemon_with_metrics
    assert Path(CHROMIUM).exists(), "Debian's chromium is missing: run `make setup` (it installs the apt package chromium)"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 960, "height": 560})
            page.goto(url + "/", timeout=30_000)
            page.wait_for_function("document.getElementById('summary').textContent.includes('refreshes:')", timeout=30_000)
            text = page.inner_text("#summary")
            # one call, so a redraw cannot come between the two lists
            yticks, xticks = page.evaluate("[...['.ytick', '.xtick']].map(c => [...document.querySelectorAll('#graph ' + c)].map(e => e.textContent))")
            canvas = page.locator("#graph").screenshot()
            blank = browser.new_page(viewport={"width": 960, "height": 560})
            blank.set_content("<svg id='graph' width='900' height='340' style='background:#1b1b1b'></svg>")
            control = blank.locator("#graph").screenshot()
        finally:
            browser.close()
    (tmp_path / "graph.png").write_bytes(canvas)
    assert re.search(r"\d+ refreshes: \d+ new, \d+ rewarp, \d+ repeat, \d+ black, \d+ none; \d+ missed", text), text
    assert yticks[0] == "0" and len(yticks) >= 3 and len(xticks) >= 1, (yticks, xticks)
    drawn, empty = _graph_pixels(canvas), _graph_pixels(control)
    assert drawn["new"] > 200 and drawn["budget"] > 100 and drawn["p2p"] > 100, drawn
    assert max(empty.values()) == 0, "negative control: an empty graph has none of the graph's colours"


PERIOD_MS = 1000 / 75
FIELDS = ["refresh", "warp_ms", "budget_ms", "new", "missed", "shown", "pose_to_photon_ms", "miss_cause"]


def _frames(spike: bool, new_style: bool = True) -> dict:
    """300 refreshes cycling through every kind, warps 2-4 ms; with ``spike`` one 180 ms warp."""
    rng = np.random.default_rng(1)
    kinds = ["new", "rewarp", "repeat", "black", "none"]
    frames = []
    for i in range(300):
        kind = kinds[i % 5]
        warp = float(rng.uniform(2, 4))
        warp = 180.0 if spike and i == 150 else warp
        missed = int(kind == "repeat")
        row = [1000 + i, round(warp, 4), 4.0, int(kind == "new"), missed,
               kind if new_style else int(kind != "none"), 14.0 + float(rng.uniform(0, 1)), "warp overran" if missed else ""]
        frames.append(row if new_style else row[:7])
    return {"period_ms": PERIOD_MS, "fields": FIELDS if new_style else FIELDS[:7], "frames": frames}


def _page_with(browser, data: dict) -> dict:
    """The page served from warp/web/index.html with ``data`` as /frames.json (Playwright's
    routing: no daemon), and what it drew."""
    import json

    html = (Path(__file__).resolve().parents[2] / "warp" / "web" / "index.html").read_bytes()
    page = browser.new_page(viewport={"width": 960, "height": 560})
    page.route("http://warpd.test/", lambda route: route.fulfill(status=200, content_type="text/html", body=html))
    page.route("http://warpd.test/frames.json", lambda route: route.fulfill(status=200, content_type="application/json", body=json.dumps(data)))
    page.goto("http://warpd.test/")
    page.wait_for_function("document.getElementById('summary').textContent.includes('refreshes:')", timeout=30_000)
    ticks = page.eval_on_selector_all("#graph .ytick", "es => es.map(e => [e.textContent, +e.getAttribute('y')])")
    bars = page.eval_on_selector_all("#graph rect.bar", "es => es.map(e => +e.getAttribute('height'))")
    note = page.locator("#clampnote")
    out = {"ticks": ticks, "bars": bars, "note": note.text_content() if note.count() else None,
           "summary": page.inner_text("#summary"), "legend": page.inner_text("#legend"),
           "clamps": page.locator("#graph .clamp").count(), "period": page.locator("#graph .period").count()}
    page.close()
    return out


def test_page_axes_clamp_legend_and_summary():
    """Fixed data through the real page: tick labels are numbers evenly spaced on a linear axis;
    one 180 ms spike is clamped (shown as such) and leaves every other bar as tall as without it
    (the control: the same data without the spike has no clamp note); every kind of refresh is in
    the legend and counted in the summary, which names its statistics; today's frames.json
    (no `shown` names) still draws."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        try:
            spiky, calm = _page_with(browser, _frames(True)), _page_with(browser, _frames(False))
            old = _page_with(browser, _frames(False, new_style=False))
            streamed_data = _frames(False)
            streamed_data["stream_fields"] = ["game_ms", "encoder_ms", "network_ms", "decode_ms", "decoder_queue_ms"]
            streamed_data["stream"] = [[1.0, 2.0, 39.0, 3.0, 4.0], [1.0, 2.0, 40.0, 3.0, 4.0], [9.0, 2.0, 41.0, 3.0, 4.0]]
            streamed = _page_with(browser, streamed_data)
        finally:
            browser.close()
    for got in (spiky, calm):
        values = [float(t) for t, _ in got["ticks"]]
        ys = [y for _, y in got["ticks"]]
        assert values[0] == 0 and len(values) >= 3 and values[-1] >= PERIOD_MS
        assert np.allclose(np.diff(values), values[1] - values[0]) and np.allclose(np.diff(ys), ys[1] - ys[0])
        assert got["period"] == 1
    assert max(float(t) for t, _ in spiky["ticks"]) < 180, "the spike sets the scale"
    assert spiky["note"] and "above" in spiky["note"] and spiky["clamps"] == 1
    assert calm["note"] is None and calm["clamps"] == 0
    normal = [i for i in range(300) if i != 150]
    np.testing.assert_allclose(np.array(spiky["bars"])[normal], np.array(calm["bars"])[normal])
    assert np.median(calm["bars"]) > 0.1 * 272                # a 3 ms bar is not a few pixels tall
    for kind in ("new frame", "rewarp", "repeat", "black", "none", "missed", "compositor budget", "period", "pose-to-photon"):
        assert kind in spiky["legend"], kind
    assert "300 refreshes: 60 new, 60 rewarp, 60 repeat, 60 black, 60 none; 60 missed (warp overran 60)" in calm["summary"]
    for stat in ("warp time: mean", "median", "p99", "compositor budget: mean", "pose-to-photon (each refresh: the mean over its scanlines): mean"):
        assert stat in calm["summary"], stat
    assert "300 refreshes: 60 new, 180 rewarp, 0 repeat, 0 black, 60 none; 60 missed" in old["summary"], old["summary"]
    # a streamed source's stages (warpd serve --source): one line of medians; none without a stream
    assert ("stream, last 3 frames (median): game 1.00 ms, encoder 2.00 ms, network 40.00 ms, decode 3.00 ms, "
            "decoder queue 4.00 ms") in streamed["summary"], streamed["summary"]
    assert "stream, last" not in calm["summary"]
