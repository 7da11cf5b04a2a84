"""--render: the real compositor in the closed loop (real EGL context, real scene, real warps).

Image error (rendered display against the scene rendered at the true pose of each band's
photon time) must tell the same story as the analytic registration error. (Here, not in
tests/latency/, because it renders: the latency tests collect without GL.)"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from latency.registration_render import Renderer
from tests.latency.synthetic import turn

ROOT = Path(__file__).resolve().parents[1]
TRACE = ROOT / "data" / "head" / "mmsys18-user1-quaternion.txt"
SMALL = (160, 120)


@pytest.fixture
def renderer(tmp_path: Path):
    r = Renderer(tmp_path / "out", eyes=1, max_size=SMALL, video=False)
    yield r
    r.close()


def _mae(res) -> float:
    return res.image_error["mae_255"]["mean"]


def test_time_warp_with_prediction_has_a_fifth_of_the_image_error_of_vsync(renderer) -> None:
    trace = turn(100.0, seconds=0.7)
    vsync = renderer.replay("carmack/vsync", trace)
    warped = renderer.replay("carmack/timewarp", trace, predict="constant-velocity")
    assert _mae(warped) * 5 <= _mae(vsync), (_mae(warped), _mae(vsync))


def test_the_image_comparison_can_fail(tmp_path: Path) -> None:
    """Negative control: the same time warp with a deliberately wrong warp pose (2 degrees of
    yaw) is no longer five times better than vsync."""
    trace = turn(100.0, seconds=0.7)
    r = Renderer(tmp_path / "out", eyes=1, max_size=SMALL, video=False, wrong_warp_deg=2.0)
    try:
        vsync = r.replay("carmack/vsync", trace)
        wrong = r.replay("carmack/timewarp", trace, predict="constant-velocity")
    finally:
        r.close()
    assert _mae(wrong) * 5 > _mae(vsync), (_mae(wrong), _mae(vsync))


def test_image_error_and_analytic_error_rank_the_strategies_the_same(renderer) -> None:
    names = ["carmack/two-cpu", "carmack/vsync", "carmack/timewarp", "carmack/continuous-warp"]
    got = [renderer.replay(n, TRACE, start_s=38.0, seconds=0.6) for n in names]   # ranks hold at 10, 20, 38, 50 s
    analytic = [r.error_deg["all"]["mean"] for r in got]
    image = [_mae(r) for r in got]
    assert np.argsort(analytic).tolist() == np.argsort(image).tolist(), (analytic, image)
    assert len(set(np.argsort(analytic).tolist())) == 4 and analytic[0] > 3 * analytic[-1]


def test_cli_render_writes_json_strip_and_video(cli, tmp_path: Path) -> None:
    out = tmp_path / "shown"
    rc, stdout, err = cli("registration", "timewarp", "--trace", str(TRACE), "--start", "38", "--seconds", "0.3",
                          "--render", "--out", str(out), "--json")
    assert rc == 0, err
    o = json.loads(stdout)["pipelines"][0]["image_error"]
    assert list(o["mae_255"]) == ["p50", "p95", "mean"]       # an error's bad tail is high
    assert list(o["psnr_db"]) == ["p50", "p5", "mean"]        # PSNR's is low: the worst 5 %
    assert o["psnr_db"]["p5"] <= o["psnr_db"]["p50"] and o["mae_255"]["p95"] >= o["mae_255"]["p50"]
    assert sorted(p.name for p in out.iterdir()) == ["image-error.json", "strip-timewarp.png", "video-timewarp.mp4"]
    for name in ("image-error.json", "strip-timewarp.png", "video-timewarp.mp4"):
        assert f"wrote {out / name}\n" in err                  # says where each file went
    assert f"timewarp: image error {o['mae_255']['p50']:.2f}/255 p50" in err and f"{o['psnr_db']['p5']:.1f} p5" in err
    per = json.loads((out / "image-error.json").read_text())["pipelines"][0]["refreshes"]
    assert len(per) == json.loads(stdout)["pipelines"][0]["refreshes"]
    import av
    with av.open(str(out / "video-timewarp.mp4")) as c:
        frames = sum(1 for _ in c.decode(video=0))
    assert frames == len(per)


def test_render_into_a_file_is_refused_and_writes_nothing(cli, tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    rc, out, err = cli("registration", "timewarp", "--trace", str(TRACE), "--seconds", "0.3", "--render", "--out", str(f))
    assert rc == 2 and err.startswith("error: ") and "--out must be a folder" in err
    assert f.read_text() == "x" and sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_every_kind_of_pipeline_renders_in_the_order_of_its_analytic_error(renderer) -> None:
    """A constant 100 deg/s turn through a torn (unsynchronized), a plain, a late-warped and a
    continuously warped pipeline: image error in the order of the analytic error."""
    names = ["carmack/vsync", "carmack/timewarp", "carmack/unsynchronized", "carmack/continuous-warp"]
    got = [renderer.replay(n, turn(100.0, seconds=0.6)) for n in names]
    analytic = [r.error_deg["all"]["mean"] for r in got]
    image = [_mae(r) for r in got]
    assert analytic == sorted(analytic, reverse=True), analytic
    assert np.argsort(analytic).tolist() == np.argsort(image).tolist(), (analytic, image)


def test_strip_and_video_labels_are_drawn_over_their_columns() -> None:
    """Every label bar carries text over each of its spans (bright pixels on the dark bar), and
    the strip is the title, the column names, then a caption over every row."""
    from latency.registration_render import LABEL_PX, label_bar, strip_image

    bar = label_bar([(0, 100, "shown"), (100, 200, "truth"), (200, 300, "")], 300)
    lit = (bar.max(axis=2) > 128)
    assert bar.shape == (LABEL_PX, 300, 3)
    assert lit[:, :100].any() and lit[:, 100:200].any() and not lit[:, 200:].any()   # empty text: nothing drawn
    a = np.full((20, 100, 3), 200, np.uint8)
    rec = {"refresh": 3, "t_s": 1.25, "mae_255": 2.0, "psnr_db": 30.0, "registration_error_deg_mean": 0.1}
    img = strip_image([(a, a, rec), (a, np.zeros_like(a), rec)], "timewarp, left eye")
    assert img.shape == (2 * LABEL_PX + 2 * (LABEL_PX + 20), 300, 3)
    rows = img[2 * LABEL_PX + LABEL_PX:][:20]
    assert (rows[:, 200:] == 0).all()                                       # equal images: no difference
    second = img[-20:]
    assert (second[:, 200:] == 255).all()                                   # 4 x 200, clipped

def test_a_streamed_pipeline_renders_through_a_real_codec(renderer) -> None:
    """H.264 (warp/codec.py) between the server's render and the client: the JSON gives the
    codec's measured times and PSNR; the client's warp still beats no client warp in the image;
    and the compression shows in the image error (negative control: a starved bitrate)."""
    trace = turn(100.0, seconds=0.7)
    warped = renderer.replay("streaming/cloud-15ms", trace, sets=["client.max_warp_ms=500"])
    plain = renderer.replay("streaming/cloud-15ms-no-client-warp", trace)
    starved = renderer.replay("streaming/cloud-15ms", trace, sets=["client.max_warp_ms=500", "encoder.bitrate_mbps=0.05"])
    for res in (warped, plain, starved):
        k = res.image_error["codec"]
        assert k["frames"] > 10 and k["encode_ms"]["mean"] > 0 and k["decode_ms"]["mean"] > 0
    good, bad = warped.image_error["codec"]["psnr_db"]["mean"], starved.image_error["codec"]["psnr_db"]["mean"]
    assert good > 30 and good > bad + 5, (good, bad)
    assert _mae(warped) * 3 < _mae(plain), (_mae(warped), _mae(plain))
    assert _mae(starved) > _mae(warped), (_mae(starved), _mae(warped))


def test_the_image_error_psnr_is_the_codecs() -> None:
    """One PSNR: the closed loop's image error and the codec's agree (closed form: a uniform
    error of 5 on every channel is 10 log10(255² / 25) dB), identical images are capped alike."""
    from latency.registration_render import image_error
    from warp.codec import psnr_db

    rng = np.random.default_rng(3)
    a = rng.integers(0, 256, (30, 40, 4), dtype=np.uint8)
    b = np.clip(a.astype(int) + rng.integers(-9, 10, a.shape), 0, 255).astype(np.uint8)
    assert image_error(a, b)[1] == pytest.approx(psnr_db(a, b), abs=1e-4)
    flat = np.full((8, 8, 3), 100, np.uint8)
    assert image_error(flat, flat + 5)[1] == pytest.approx(10 * np.log10(255.0 ** 2 / 25), abs=1e-9)
    assert image_error(a, a)[1] == psnr_db(a, a) == 100.0
