"""Streamed pipelines (latency/streaming.py): analytic checks with fixed stage times, each with
a negative control, loss counts against their binomial and geometric means, ALVR's statistics
against the budget's own stages, bad configs, and the closed loop on a real head trace."""

from __future__ import annotations

import json

import numpy as np
import pytest

from latency.cli import main
from latency.config import load_pipeline
from latency.errors import LatencyConfigError
from latency.metrics import run_budget
from latency.streaming import model_for, pipelined_ns

TRACE = "data/head/mmsys18-user1-quaternion.txt"

# 100 Hz (10 ms refreshes), ideal sensor, no display delay, fixed stage times: a frame is
# decoded 9.1 ms after its vsync (0.5 + 2 + 1 + 2 game, 0.5 server compositor, 2 encoder,
# 0.1 serialisation, 1 decoder) and taken by the client compositor at 9.5 ms.
BASE = """
name = "base"
[run]
frames = 40
warmup_frames = 12
[stream]
enabled = true
[cpu]
input_ms = 0.5
simulation_ms = 2.0
render_ms = 1.0
[gpu]
draw_ms = 2.0
[server]
compositor_ms = 0.5
[encoder]
ms = 2.0
slices = 1
bitrate_mbps = 100.0
[network]
one_way_ms = 0.0
bandwidth_mbps = 10000.0
[decoder]
ms = 1.0
[client]
warp = "none"
compositor_ms = 0.25
lead_ms = 0.5
[display]
refresh_hz = 100.0
width_px = 640
height_px = 480
"""


@pytest.fixture
def base(tmp_path):
    p = tmp_path / "base.toml"
    p.write_text(BASE)

    def load(*sets: str, frames: int | None = None):
        return load_pipeline(str(p), sets=list(sets), frames=frames)
    return load


def _means(f):
    return f.view["all"]["mean"], f.action["all"]["mean"], f.age["all"]["mean"]


def test_network_delay_without_client_warp_adds_its_round_trip_to_view_latency(base):
    """10 ms each way = one refresh down: the pose is 10 ms older when the game reads it and the
    frame is shown one refresh later, so view and action latency grow by 20 ms, and so does the
    content age (counted from the instant the game's pose left the client: the round trip)."""
    v0, a0, c0 = _means(run_budget(base()))
    v1, a1, c1 = _means(run_budget(base("network.one_way_ms=10.0")))
    assert v1 - v0 == pytest.approx(20.0, abs=1e-3)
    assert a1 - a0 == pytest.approx(20.0, abs=1e-3)
    assert c1 - c0 == pytest.approx(20.0, abs=1e-3)
    # negative control: 4 ms each way still makes the same refresh's compositor (0.4 ms margin
    # less 4 ms would not: it does not), so only the uplink shows, and the frames come a refresh
    # later: a check of "+ 2 x one way" would fail here
    v2, _, _ = _means(run_budget(base("network.one_way_ms=4.0")))
    assert v2 - v0 == pytest.approx(4.0 + 10.0, abs=1e-3) and v2 - v0 != pytest.approx(8.0, abs=0.5)


def test_with_client_rotation_warp_view_latency_does_not_change_and_content_age_does(base):
    v0, a0, c0 = _means(run_budget(base("client.warp=rotation", "client.max_warp_ms=1000")))
    v1, a1, c1 = _means(run_budget(base("client.warp=rotation", "client.max_warp_ms=1000", "network.one_way_ms=10.0")))
    assert v1 == pytest.approx(v0, abs=1e-6)
    assert c1 - c0 == pytest.approx(20.0, abs=1e-3) and a1 - a0 == pytest.approx(20.0, abs=1e-3)
    # the client's view latency is its own: the warp's lead and scanout, 0.5 ms + half of 10 ms
    assert v0 == pytest.approx(0.5 + 5.0, abs=0.1)
    # negative control: without the client warp the same network does change the view latency
    vn, _, _ = _means(run_budget(base("network.one_way_ms=10.0")))
    assert vn - v1 > 20          # the round trip and more: the frame's own path


@pytest.mark.parametrize("slices, expect_ms", [(1, 8 + 4 + 6), (4, 2 + 1 + 1.5 + 3 * 2), (8, 1 + 0.5 + 0.75 + 7 * 1)])
def test_slices_save_what_pipelining_predicts(base, slices, expect_ms):
    """Encoder 8 ms, serialisation 4 ms (1 Mbit a frame at 250 Mbit/s), decoder 6 ms, each cut in
    N slices that leave as they are done: from the server compositor's end to the last slice
    decoded takes one slice through every stage plus N - 1 slices at the slowest stage's pace."""
    cfg = base("display.refresh_hz=60.0", "encoder.ms=8.0", "encoder.bitrate_mbps=60.0",
               "network.bandwidth_mbps=250.0", "decoder.ms=6.0", f"encoder.slices={slices}",
               "client.lead_ms=1.0")
    log = model_for(cfg).run()
    done = log.frame_array("dec_end") >= 0
    took = (log.frame_array("dec_end") - log.frame_array("sc_end"))[done]
    assert np.all(took == round(expect_ms * 1e6)), np.unique(took)
    assert pipelined_ns(8_000_000, 4_000_000 // slices, 6_000_000, 0, slices) == round(expect_ms * 1e6)
    # negative control: a naive "each stage 1/N as long, one after the other" is wrong for N > 1
    naive = (8 + 4 + 6) / slices
    assert (slices == 1) == bool(np.all(took == round(naive * 1e6)))


def test_the_budget_stages_of_a_sliced_frame_add_up_and_fall_in_the_encoder_downlink_decoder(base):
    f1 = run_budget(base("encoder.ms=8.0", "decoder.ms=6.0", "display.refresh_hz=60.0", "client.lead_ms=1.0"))
    f8 = run_budget(base("encoder.ms=8.0", "decoder.ms=6.0", "display.refresh_hz=60.0", "client.lead_ms=1.0",
                         "encoder.slices=8"))
    path = ("encoder", "downlink", "decoder")
    s1 = sum(f1.stages[n]["all"] for n in path)
    s8 = sum(f8.stages[n]["all"] for n in path)
    ser = 100e6 / 60 / 10_000e6 * 1e3          # 0.1667 ms a frame
    assert s1 == pytest.approx(8 + ser + 6, abs=1e-3)
    assert s8 == pytest.approx(1 + ser / 8 + 0.75 + 7 * 1, abs=1e-3)
    assert sum(s["all"] for s in f8.stages.values()) == pytest.approx(f8.view["all"]["mean"], abs=1e-3)


def test_loss_with_skip_loses_frames_as_often_as_a_slice_is_lost(base):
    p, n = 0.2, 4
    f = run_budget(base(f"network.loss={p}", "network.on_loss=skip", f"encoder.slices={n}", "client.warp=rotation",
                        "client.max_warp_ms=1000", frames=400))
    st = f.stream["stream"]
    share, expect = st["frames_lost"] / st["frames_sent"], 1 - (1 - p) ** n
    assert abs(share - expect) < 5 * np.sqrt(expect * (1 - expect) / st["frames_sent"]), (share, expect)
    assert st["slices_retransmitted"] == 0
    assert abs(st["frames_shown"] - (st["frames_sent"] - st["frames_lost"])) <= 2    # (the run's two ends)
    cfg = base(f"network.loss={p}", "network.on_loss=skip", f"encoder.slices={n}", frames=100)
    log = model_for(cfg).run()
    from latency.shown import Showing, scan_positions
    shown = Showing(cfg, log).refreshes(cfg.warmup_frames, cfg.frames, scan_positions(cfg)).frame
    lost = log.frame_array("lost")
    assert lost.sum() > 0 and not lost[np.unique(shown)].any()      # a lost frame is never shown
    assert f.frames_repeated > 0        # the client re-warps the last frame it has
    # negative control: no loss, nothing lost
    g = run_budget(base("network.on_loss=skip", f"encoder.slices={n}", frames=100))
    assert g.stream["stream"]["frames_lost"] == 0 and g.frames_repeated == 0


def test_loss_with_retransmit_sends_slices_again_as_often_as_a_geometric_count(base):
    p, n = 0.2, 4
    f = run_budget(base(f"network.loss={p}", f"encoder.slices={n}", "network.one_way_ms=1.0", frames=400))
    st = f.stream["stream"]
    slices = st["frames_sent"] * n
    mean, sd = p / (1 - p), np.sqrt(p) / (1 - p)       # resends per slice until one gets through
    assert abs(st["slices_retransmitted"] / slices - mean) < 5 * sd / np.sqrt(slices)
    assert st["frames_lost"] == 0
    g = run_budget(base(f"encoder.slices={n}", "network.one_way_ms=1.0", frames=100))
    assert g.stream["stream"]["slices_retransmitted"] == 0
    assert f.stages["downlink"]["all"] > g.stages["downlink"]["all"]


def test_max_warp_share_is_the_refreshes_whose_frame_is_older_than_the_limit(base):
    """Poses sent as sampled: the frame's age at a refresh's first photon, with a new frame every
    refresh, is the no-warp pipeline's view latency at the first line: a limit just under it is
    hit by every refresh, just over it by none; held frames show the view they were rendered for."""
    sampled = "client.pose_up=sampled"
    plain = run_budget(base("network.one_way_ms=10.0"))
    age = plain.view["first"]["mean"]
    assert plain.view["first"]["min"] == plain.view["first"]["max"] == age
    under = run_budget(base("network.one_way_ms=10.0", "client.warp=rotation", f"client.max_warp_ms={age - 0.5}", sampled))
    over = run_budget(base("network.one_way_ms=10.0", "client.warp=rotation", f"client.max_warp_ms={age + 0.5}", sampled))
    assert under.stream["stream"]["stale_share"] == 1.0 and over.stream["stream"]["stale_share"] == 0.0
    held = run_budget(base("network.one_way_ms=10.0", "client.warp=rotation", f"client.max_warp_ms={age - 0.5}",
                           "client.on_stale=hold", sampled))
    assert held.view["all"]["mean"] == pytest.approx(plain.view["all"]["mean"], abs=1e-6)
    assert over.view["all"]["mean"] < plain.view["all"]["mean"] - 20      # negative control: warped, not held
    # clamped: the view's sample goes max/age of the way from the frame's to the warp's (as the
    # pose does in warp.limits.limit_pose), so at the first line the view latency is
    # age - (age - own) * max / age, own being the warp's own view latency there
    limit = age - 4.0
    clamped = run_budget(base("network.one_way_ms=10.0", "client.warp=rotation", f"client.max_warp_ms={limit}", sampled))
    own = over.view["first"]["mean"]
    assert clamped.view["first"]["mean"] == pytest.approx(age - (age - own) * limit / age, abs=1e-3)
    assert clamped.view["first"]["mean"] > own + 1       # negative control: a clamp that warped all the way
    # with jitter, some refreshes: between the two
    mixed = run_budget(base('network.one_way_ms={dist="uniform", low_ms=9.0, high_ms=11.0}', "client.warp=rotation",
                            f"client.max_warp_ms={age}", sampled, frames=200))
    assert 0.05 < mixed.stream["stream"]["stale_share"] < 0.95


def test_a_predicted_pose_ages_from_the_display_time_it_was_predicted_to(base):
    """client.pose_up = predicted (the default): the pose goes up predicted to its send time plus
    the lead the client learned (photon time of the middle line - send time, a new frame every
    refresh here, so the lead is that constant), and a frame's warp age counts from there: at the
    first line it is minus half the scan, so no limit over zero is hit, however old the frame."""
    cfg = base("network.one_way_ms=10.0", "client.warp=rotation", "client.max_warp_ms=0.5")
    f = run_budget(cfg)
    assert f.stream["stream"]["stale_share"] == 0.0
    log = model_for(cfg).run()
    shown = log.frame_array("dec_end") >= 0
    target, sent = log.frame_array("view_target")[shown], log.frame_array("view_sent")[shown]
    lead = target[20:] - sent[20:]
    assert np.all(lead == lead[0]) and lead[0] > 20e6       # the round trip and more, learned, constant
    # negative control: the same pose sent as sampled is past the limit at every refresh
    s = run_budget(base("network.one_way_ms=10.0", "client.warp=rotation", "client.max_warp_ms=0.5", "client.pose_up=sampled"))
    assert s.stream["stream"]["stale_share"] == 1.0


def test_alvr_statistics_add_up_and_what_they_leave_out_reaches_the_photons(base):
    f = run_budget(base('network.one_way_ms={dist="normal", mean_ms=3.0, sd_ms=0.5}', "display.processing_ms=2.0",
                        "sensor.rate_hz=500.0", "encoder.slices=4"))
    a, x = f.stream["alvr"], f.stream["beyond_alvr"]
    parts = [k for k in a if k != "total_pipeline_latency_ms"]
    assert sum(a[k] for k in parts) == pytest.approx(a["total_pipeline_latency_ms"], abs=1e-3)
    # a new frame every refresh (no repeat): ALVR's network is what the budget calls up- and downlink
    assert f.frames_repeated == 0
    assert a["network_ms"] == pytest.approx(f.stages["uplink"]["all"] + f.stages["downlink"]["all"], abs=1e-3)
    assert a["encoder_ms"] == pytest.approx(f.stages["encoder"]["all"], abs=1e-3)
    # ALVR's total plus the sensor, the scanout and the panel: the view latency of every line
    assert x["display_ms"] == pytest.approx(2.0) and x["scanout_ms"] > 4
    assert x["photon_latency_ms"] == pytest.approx(f.view["all"]["mean"], abs=1e-3)
    assert a["total_pipeline_latency_ms"] < f.view["all"]["mean"] - 6      # negative control: ALVR's total is short


def test_server_side_options_set_the_frames_view(base):
    """View bypass samples the game's view at render start (1 + 0.5 ms later than with the
    simulation's input); the server's time warp at its compositor (later still)."""
    # (the client compositor late enough that view bypass's extra 0.5 ms of input still makes it)
    v = {w: run_budget(base(f"server.warp={w}", "network.one_way_ms=10.0", "client.lead_ms=0.25")).view["all"]["mean"]
         for w in ("none", "view-bypass", "timewarp")}
    assert v["none"] - v["view-bypass"] == pytest.approx(2.5, abs=1e-3)       # input 0.5 + simulation 2
    assert v["none"] - v["timewarp"] == pytest.approx(0.5 + 2 + 1 + 2, abs=1e-3)   # up to the GPU's end
    assert load_pipeline("streaming/cloud-15ms").input.view == "simulation"


def test_compare_a_local_and_a_streamed_pipeline_shows_the_network_per_stage(capsys):
    assert main(["compare", "carmack/timewarp", "streaming/cloud-15ms-no-client-warp", "--frames", "30", "--json"]) == 0
    saved = json.loads(capsys.readouterr().out)["saved_ms"]
    assert saved["stage uplink"] < -13 and saved["stage downlink"] < -13     # what streaming costs
    assert "stage encoder" in saved and "stage decoder_queue" in saved
    assert saved["view all"] < -40


@pytest.mark.parametrize("sets, key, what", [
    (["warp.mode=late"], "warp.mode", "server.warp and client.warp"),
    (["server.warp=nearby"], "server.warp", "must be one of"),
    (["encoder.slices=0"], "encoder.slices", ">= 1"),
    (["network.loss=0.9"], "network.loss", "<= 0.5"),
    (["encoder.bitrate_mbps=20000"], "encoder.bitrate_mbps", "bandwidth"),
    (["client.lead_ms=15"], "client.lead_ms", "frame period"),
    (['network.one_way_ms={dist="normal", mean_ms=3}'], "network.one_way_ms", "sd_ms"),
    (["client.warp=sideways"], "client.warp", "must be one of"),
])
def test_malformed_streaming_configs_are_one_line_errors_naming_the_key(base, capsys, sets, key, what):
    with pytest.raises(LatencyConfigError) as err:
        base(*sets)
    assert key in err.value.where and what in err.value.what
    code = main(["budget", "streaming/wifi6-alvr", "--frames", "5", *[a for s in sets for a in ("--set", s)]])
    out = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(out) == 1 and out[0].startswith("error: ") and key in out[0], out


def test_a_streaming_key_in_a_local_pipeline_is_an_error_and_false_plays_a_streamed_file_locally(tmp_path, capsys):
    p = tmp_path / "local.toml"
    p.write_text('[server]\nwarp = "timewarp"\n')
    assert main(["budget", str(p), "--frames", "5"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: {p}: server.warp: is a streamed pipeline's key: add stream.enabled = true"
    local = load_pipeline("streaming/cloud-15ms", sets=["stream.enabled=false"])
    assert local.stream is None and local.warp.mode == "none"
    f = run_budget(load_pipeline("streaming/cloud-15ms", sets=["stream.enabled=false"], frames=20))
    assert f.stream is None and "uplink" not in f.stages       # negative control of the stages above


def test_every_shipped_streaming_config_budgets_and_cites_its_numbers():
    import configs
    names = [n for n in configs.names("pipelines") if n.startswith("streaming/")]
    assert len(names) == 8         # wigig, wifi6 and cloud with their variants, and the daemon's own (warpd-stream)
    for name in names:
        path, _ = configs.load("pipelines", name)
        for line in path.read_text().splitlines():
            value = line.split("=", 1)[1].strip() if "=" in line and not line.startswith("#") else ""
            if value[:1].isdigit() or value.startswith("{"):          # every number says where it is from
                assert "#" in line, f"{path.name}: {line!r} cites no source"
        f = run_budget(load_pipeline(name, frames=20))
        assert set(f.stream) == {"alvr", "beyond_alvr", "stream"}


def test_registration_on_a_streamed_pipeline_client_warp_server_warp_and_the_limit(capsys):
    args = ["registration", "streaming/cloud-15ms-no-client-warp", "streaming/cloud-15ms",
            "streaming/cloud-15ms-server-timewarp", "--trace", TRACE, "--start", "30", "--seconds", "2", "--json",
            "--set", "report.lines=9"]
    assert main(args) == 0
    res = {p["pipeline"]: p for p in json.loads(capsys.readouterr().out)["pipelines"]}
    off, rot, srv = (res[n] for n in ("cloud-15ms-no-client-warp", "cloud-15ms", "cloud-15ms-server-timewarp"))
    e = {n: r["registration_error_deg"]["all"]["mean"] for n, r in res.items()}
    assert e["cloud-15ms"] < e["cloud-15ms-server-timewarp"] < e["cloud-15ms-no-client-warp"]
    # the pose goes up predicted to when its frame is shown (client.pose_up's default), so the
    # warp ages from there: a frame older than the limit is warped in full, never clamped
    assert rot["stream"]["max_warp_share"] == 0.0 and off["stream"]["max_warp_share"] == 0.0
    assert srv["stream"]["server_warp"] == "timewarp"
    # sent as sampled, the same frame is past the 35 ms limit at every refresh: clamped, its error larger
    assert main(["registration", "streaming/cloud-15ms"] + args[4:] + ["--set", "client.pose_up=sampled"]) == 0
    clamped = json.loads(capsys.readouterr().out)["pipelines"][0]
    assert clamped["stream"]["max_warp_share"] == 1.0
    assert clamped["registration_error_deg"]["all"]["mean"] > 2 * e["cloud-15ms"]
    # ... and with a limit no frame reaches, the client warp sees the head at its own sample again
    assert main(["registration", "streaming/cloud-15ms"] + args[4:] + ["--set", "client.pose_up=sampled",
                                                                       "--set", "client.max_warp_ms=500"]) == 0
    free = json.loads(capsys.readouterr().out)["pipelines"][0]
    assert free["stream"]["max_warp_share"] == 0.0
    assert free["registration_error_deg"]["all"]["mean"] < 0.5 * clamped["registration_error_deg"]["all"]["mean"]


def test_a_pose_paced_server_renders_each_pose_on_arrival_and_content_age_grows_by_the_round_trip(base):
    """server.pacing = "pose" (warpd stream-server): the client sends its sample when its warp
    ends (0.25 ms before the vsync), the server renders it on arrival, the frame is decoded 9.1 ms
    after it left plus the link both ways. One way 0 ms: decoded at +8.85 ms after the vsync,
    shown a refresh later; 10 ms: +28.85 ms, three refreshes later: content age +20 ms exactly
    (the round trip), and the game reads each pose exactly one way after it left."""
    pose = ("server.pacing=pose", "client.warp=rotation", "client.max_warp_ms=1000")
    f0, f10 = run_budget(base(*pose)), run_budget(base(*pose, "network.one_way_ms=10.0"))
    assert f10.age["first"]["mean"] - f0.age["first"]["mean"] == pytest.approx(20.0, abs=1e-6)
    assert f10.view["all"]["mean"] == pytest.approx(f0.view["all"]["mean"], abs=1e-6)   # the client's own warp
    log = model_for(base(*pose, "network.one_way_ms=10.0")).run()
    got = log.frame_array("game_read") >= 0
    assert np.all((log.frame_array("game_read") - log.frame_array("game_sent"))[got][1:] == 10_000_000)
    # 2 ms each way: decoded at +12.85 ms, just after the next refresh's compositor: one refresh later
    f2 = run_budget(base(*pose, "network.one_way_ms=2.0"))
    assert f2.age["first"]["mean"] - f0.age["first"]["mean"] == pytest.approx(10.0, abs=1e-6)
    # a server busier than a refresh (encoder 12 ms) takes the next pose (the newest, arrived
    # meanwhile) only once it has encoded: a frame every 18 ms (input 0.5 + simulation 2 + the GPU
    # to 5.5 + server compositor 0.5 + encoder 12); negative control: paced by its own vsync, a
    # frame every refresh (they queue at the encoder)
    slow = model_for(base(*pose, "encoder.ms=12.0", "network.bandwidth_mbps=100000")).run()
    clocked = model_for(base("client.warp=rotation", "encoder.ms=12.0", "network.bandwidth_mbps=100000")).run()
    span = slice(20, 40)
    assert np.all(np.diff(slow.frame_array("cpu_start")[span]) == 18_000_000)
    assert np.all(np.diff(clocked.frame_array("cpu_start")[span]) == 10_000_000)


def test_an_adaptive_client_wakes_as_the_daemon_model_does(base, tmp_path):
    """client.pacer = "adaptive": the streamed client's compositor is woken by the daemon's own
    pacer, so with the same warp times its view latency is the local daemon model's (warp.pacer =
    "adaptive", the same panel), and not the fixed lead's (negative control)."""
    streamed = run_budget(base("client.warp=rotation", "client.max_warp_ms=1000", "client.pacer=adaptive",
                               "client.compositor_ms=0.25"))
    local = tmp_path / "local.toml"
    local.write_text(BASE.replace("[stream]\nenabled = true\n", "").split("[server]")[0]
                     + '[warp]\nmode = "late"\npacer = "adaptive"\nduration_ms = 0.25\n'
                     + "[display]\nrefresh_hz = 100.0\nwidth_px = 640\nheight_px = 480\n")
    daemon = run_budget(load_pipeline(str(local)))
    assert streamed.view["all"]["mean"] == pytest.approx(daemon.view["all"]["mean"], abs=1e-6)
    fixed = run_budget(base("client.warp=rotation", "client.max_warp_ms=1000", "client.compositor_ms=0.25"))
    assert abs(fixed.view["all"]["mean"] - daemon.view["all"]["mean"]) > 0.5
