"""warp.scan: scanline numbering per direction, and the GL-side coefficients that must agree
with it (the shaders only see GL pixel indices, y from the bottom)."""

import numpy as np
import pytest

from warp.errors import WarpError
from warp.eye import SCAN_DIRECTIONS
from warp.scan import gl_scan_coefficients, scan_fractions, scanline_count, scanline_of

W, H = 7, 5


@pytest.mark.parametrize(
    "direction,first_pixel,last_pixel",
    [("top-to-bottom", (0, 3), (4, 3)), ("bottom-to-top", (4, 0), (0, 6)), ("left-to-right", (2, 0), (2, 6)), ("right-to-left", (2, 6), (2, 0))],
)
def test_first_and_last_scanline_per_direction(direction, first_pixel, last_pixel):
    line = scanline_of(W, H, direction)
    assert line[first_pixel] == 0 and line[last_pixel] == scanline_count(W, H, direction) - 1


@pytest.mark.parametrize("direction", SCAN_DIRECTIONS)
def test_gl_coefficients_give_the_same_fraction_as_displayed_pixels(direction):
    a, b, c = gl_scan_coefficients(W, H, direction)
    rows, cols = np.mgrid[0:H, 0:W]
    gl_y = H - 1 - rows  # GL pixel row of displayed row r
    np.testing.assert_allclose(a * cols + b * gl_y + c, scan_fractions(W, H, direction), atol=1e-12)


def test_unknown_direction_is_named():
    with pytest.raises(WarpError, match="scan: direction must be one of"):
        scanline_of(W, H, "diagonal")
