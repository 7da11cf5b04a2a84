"""A trace-replay test, as a user of m2p would write one (docs/trace-replay-tests.md).

Replay the real head trace shipped with m2p (one viewer of a 360° video, 272 s, MMSys'18)
through two of the article's strategies and assert on what the user would see wrong: late
time warp with constant-velocity prediction must cut the 99th percentile of the registration
error at least five-fold against plain vsync without prediction.
"""

from pathlib import Path

from latency import registration

TRACE = Path(__file__).resolve().parent.parent / "data" / "head" / "mmsys18-user1-quaternion.txt"


def test_time_warp_with_prediction_cuts_p99_registration_error_five_fold():
    baseline = registration("vsync", TRACE, predict="none")
    warped = registration("timewarp", TRACE, predict="constant-velocity")

    before, after = baseline.error_deg["all"]["p99"], warped.error_deg["all"]["p99"]
    assert after * 5 <= before, f"p99 {before:.3f} deg -> {after:.3f} deg is less than a 5x cut"
    # the same figure in pixels at the panel's centre
    assert warped.error_px["all"]["p99"] == round(after * warped.px_per_deg, 3) or abs(
        warped.error_px["all"]["p99"] - after * warped.px_per_deg) < 0.01
