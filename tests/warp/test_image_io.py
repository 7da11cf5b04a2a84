"""warp.image_io: PNG and .npy in and out, atomic writes, one-line errors naming the file."""

import os

import numpy as np
import pytest

from warp.errors import WarpError
from warp.image_io import read_depth, read_png, write_depth, write_png


def test_png_round_trip_keeps_row_0_on_top(tmp_path, pattern):
    img = pattern(12, 7)
    img[0, 0] = (255, 0, 0, 255)
    write_png(tmp_path / "a.png", img)
    back = read_png(tmp_path / "a.png")
    np.testing.assert_array_equal(back, img)
    assert os.listdir(tmp_path) == ["a.png"]  # no temporary left behind


def test_rgb_png_reads_as_opaque_rgba(tmp_path, pattern):
    write_png(tmp_path / "rgb.png", pattern(5, 4)[..., :3].copy())
    back = read_png(tmp_path / "rgb.png")
    assert back.shape == (4, 5, 4) and (back[..., 3] == 255).all()


def test_depth_round_trip(tmp_path):
    d = np.linspace(0.5, 9.0, 20, dtype=np.float32).reshape(4, 5)
    write_depth(tmp_path / "d.npy", d)
    np.testing.assert_array_equal(read_depth(tmp_path / "d.npy"), d)


@pytest.mark.parametrize(
    "content,match",
    [(None, "no such file"), (b"not a png", "not a readable image")],
)
def test_bad_png_is_one_error_naming_the_file(tmp_path, content, match):
    path = tmp_path / "x.png"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(WarpError, match=match) as err:
        read_png(path)
    assert str(path) in err.value.line()


@pytest.mark.parametrize(
    "array,match",
    [(np.ones((3,), np.float32), "2-D float"), (np.ones((2, 2), np.int32), "2-D float"), (np.array([[1.0, -1.0]]), "positive"), (np.array([[1.0, np.nan]]), "finite")],
)
def test_bad_depth_is_named(tmp_path, array, match):
    np.save(tmp_path / "d.npy", array)
    with pytest.raises(WarpError, match=match):
        read_depth(tmp_path / "d.npy")


def test_failed_write_leaves_nothing(tmp_path):
    with pytest.raises(WarpError, match="cannot write"):
        write_png(tmp_path / "missing-dir" / "a.png", np.zeros((2, 2, 4), np.uint8))
    assert not (tmp_path / "missing-dir").exists()
    with pytest.raises(WarpError, match="uint8"):
        write_png(tmp_path / "b.png", np.zeros((2, 2, 4), np.float32))
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("values,name", [
    (np.array([[0, 1, 128, 129], [257, 32767, 65278, 65535]], np.uint16), "g.png"),  # Pillow: I;16
    (np.array([[0, 1, 128, 129], [257, 32767, 65278, 65535]], np.int32), "g.tiff"),  # Pillow: I
])
def test_16_bit_greyscale_is_scaled_to_8_bits(tmp_path, values, name):
    from PIL import Image

    Image.fromarray(values).save(tmp_path / name)
    with Image.open(tmp_path / name) as im:
        assert im.mode in ("I;16", "I")
    got = read_png(tmp_path / name)
    np.testing.assert_array_equal(got[..., 0], np.round(values / 257.0).astype(np.uint8))
    np.testing.assert_array_equal(got[..., 1], got[..., 0])
    assert (got[..., 3] == 255).all()


def test_32_bit_values_beyond_16_bits_are_refused(tmp_path):
    from PIL import Image

    Image.fromarray(np.array([[0, 70000]], np.int32)).save(tmp_path / "i32.tiff")
    with pytest.raises(WarpError, match="outside 0..65535"):
        read_png(tmp_path / "i32.tiff")


def test_image_larger_than_max_size_is_refused_before_decoding(tmp_path, pattern):
    write_png(tmp_path / "a.png", pattern(12, 7))
    with pytest.raises(WarpError, match="image is 12x7 pixels; this GL driver takes at most 11x100"):
        read_png(tmp_path / "a.png", max_size=(11, 100))
    assert read_png(tmp_path / "a.png", max_size=(12, 7)).shape == (7, 12, 4)


def _png16(path, a: np.ndarray) -> None:
    """Write (H, W, C) uint16 as a 16-bit PNG by hand (Pillow cannot write 16-bit colour): the
    PNG layout of IHDR (bit depth 16, colour type 4 = grey+alpha, 2 = RGB, 6 = RGBA), one
    zlib-compressed IDAT of filter-0 big-endian rows, IEND."""
    import struct
    import zlib

    h, w, c = a.shape
    raw = b"".join(b"\0" + a[y].astype(">u2").tobytes() for y in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", w, h, 16, {2: 4, 3: 2, 4: 6}[c], 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


@pytest.mark.parametrize("channels", [2, 3, 4])
def test_16_bit_colour_and_alpha_pngs_keep_their_levels(tmp_path, channels):
    rng = np.random.default_rng(channels)
    a = rng.integers(0, 65536, size=(6, 7, channels), dtype=np.uint16)
    _png16(tmp_path / "c16.png", a)
    got = read_png(tmp_path / "c16.png").astype(float)
    want = np.round(a / 257.0)
    rgb = np.repeat(want[..., :1], 3, axis=2) if channels == 2 else want[..., :3]
    alpha = want[..., -1] if channels in (2, 4) else np.full(a.shape[:2], 255.0)
    np.testing.assert_allclose(got[..., :3], rgb, atol=1)  # Pillow keeps the high byte: v // 256
    np.testing.assert_allclose(got[..., 3], alpha, atol=1)
