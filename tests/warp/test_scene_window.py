"""Scene.render(window=...): a rectangle of the image rendered on its own equals those pixels
of the whole render (the closed loop renders its ground truth band by band)."""

import numpy as np
import pytest

from devices.pose import Pose
from warp.errors import WarpError
from warp.eye import Fov
from warp.scene import Scene

FOV = Fov.from_degrees(-50, 40, 35, -45)


@pytest.mark.parametrize("window", [(0, 0, 120, 10), (0, 37, 120, 23), (31, 0, 17, 90), (5, 80, 100, 10)])
def test_window_equals_the_pixels_of_the_whole_render(ctx, window) -> None:
    scene = Scene(ctx)
    pose = Pose((0.05, 0.2, 0.01, 0.978), (0.0, 0.0, 0.0))
    whole = scene.render(pose, FOV, 120, 90)
    x, y, w, h = window
    part = scene.render(pose, FOV, 120, 90, window=window)
    got, want = part.color[..., :3].astype(float), whole.color[y:y + h, x:x + w, :3].astype(float)
    assert got.shape == want.shape
    assert np.abs(got - want).mean() < 0.5 and np.abs(got - want).max() <= 8
    # negative control: the same rectangle one row off differs
    dy, dx = (1 if y + h < 90 else -1, 0) if h < 90 else (0, 1)
    off = whole.color[y + dy:y + h + dy, x + dx:x + w + dx, :3].astype(float)
    assert np.abs(got - off).mean() > 2 * np.abs(got - want).mean() + 0.5
    scene.release()


def test_window_outside_the_image_is_refused(ctx) -> None:
    scene = Scene(ctx)
    with pytest.raises(WarpError):
        scene.render(Pose(), FOV, 120, 90, window=(100, 0, 30, 10))
    scene.release()


def test_colour_only_render_has_the_same_colour_and_no_depth(ctx) -> None:
    scene = Scene(ctx)
    pose = Pose((0.0, 0.3, 0.0, 0.954), (0.0, 0.0, 0.0))
    full, colour = scene.render(pose, FOV, 64, 48), scene.render(pose, FOV, 64, 48, depth=False)
    assert colour.depth is None and full.depth is not None
    np.testing.assert_array_equal(colour.color, full.color)
    scene.release()
