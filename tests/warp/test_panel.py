"""What the panel shows at each vsync (warp.daemon.records.Panel), against the rule written out
by hand: at vsync n the newest image complete by then; ``new`` the first vsync a client frame is
on screen, warped for that refresh and on time."""

import numpy as np

from warp.daemon.records import NEW, REPEAT, REWARP, SAMPLED_LINES
from warp.panel import Image, Panel
from warp.pacing import VsyncClock

CLOCK = VsyncClock(100)            # vsync n at n * 10 ms
MS = 1_000_000


def _image(frame: int, done_ms: float, sample_ms: float) -> Image:
    return Image(NEW, frame, np.full(SAMPLED_LINES, int(sample_ms * MS), np.int64), int(done_ms * MS))


def _rows(panel: Panel, n: int, image: Image, late: bool) -> list[tuple[int, int, int, int]]:
    lines = np.full(SAMPLED_LINES, late)
    return [(k, shown, img.frame, int(samples[0] // MS)) for k, shown, img, samples, _ in panel.refresh(n, CLOCK, image, lines, 0)]


def test_on_time_refreshes_show_new_then_rewarp():
    p = Panel()
    assert _rows(p, 1, _image(7, 8, 7), False) == [(1, NEW, 7, 7)]
    assert _rows(p, 2, _image(7, 18, 17), False) == [(2, REWARP, 7, 17)]
    assert _rows(p, 3, _image(8, 28, 27), False) == [(3, NEW, 8, 27)]


def test_a_frame_first_warped_late_is_new_where_it_is_first_on_time():
    """Frame 8's warp for vsync 2 ends at 21 ms, after the vsync: vsync 2 repeats frame 7; the
    warp of frame 8 for vsync 3 is on time and supersedes the late image before the panel ever
    scans it out, so vsync 3 is the first to show frame 8: new, not a re-warp."""
    p = Panel()
    _rows(p, 1, _image(7, 8, 7), False)
    assert _rows(p, 2, _image(8, 21, 17), True) == [(2, REPEAT, 7, 7)]
    assert _rows(p, 3, _image(8, 28, 27), False) == [(3, NEW, 8, 27)]


def test_a_late_image_is_on_screen_at_the_vsyncs_it_was_the_newest_complete():
    """No refresh targets vsync 3: it shows the late image of frame 8 (complete at 21 ms, its
    pose sample 17 ms), so the warp of frame 8 for vsync 4 re-warps a frame already shown."""
    p = Panel()
    _rows(p, 1, _image(7, 8, 7), False)
    assert _rows(p, 2, _image(8, 21, 17), True) == [(2, REPEAT, 7, 7)]
    assert _rows(p, 4, _image(8, 38, 37), False) == [(3, REPEAT, 8, 17), (4, REWARP, 8, 37)]
