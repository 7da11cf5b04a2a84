"""warp/codec.py: the zero-latency H.264 encoder and decoder at tiny sizes, and PSNR."""

import itertools
import math

import numpy as np
import pytest

from warp.codec import CodecError, Decoder, Encoder, psnr_db, slice_count


def _fake_clock(step_ns=1000):
    counter = itertools.count(0, step_ns)
    return lambda: next(counter)


def _scene(i, w=64, h=64):
    """A smooth moving gradient with a bar: compressible, different each frame."""
    y, x = np.mgrid[0:h, 0:w]
    img = np.empty((h, w, 3), np.uint8)
    img[..., 0] = x * 3 + i       # no wrap-around: chroma subsampling blurs sharp colour edges
    img[..., 1] = y * 3
    img[..., 2] = 128
    img[:, (i * 4) % w: (i * 4) % w + 6, 1] = 250
    return img


def test_round_trip_one_packet_per_frame_and_times_from_the_passed_clock():
    enc = Encoder(64, 64, bitrate_mbps=20, slices=1, rate_hz=60, clock=_fake_clock(1000))
    dec = Decoder(clock=_fake_clock(500))
    for i in range(6):
        img = _scene(i)
        e = enc.encode(img)
        assert e.encode_ns == 1000          # one tick of the fake clock: timed by the caller's clock
        assert e.keyframe == (i == 0)
        d = dec.decode(e.data)              # one packet in, its frame out at once: zero latency
        assert d.decode_ns == 500
        assert d.image.shape == (64, 64, 3)
        assert psnr_db(d.image, img) > 30
        # negative control: the previous frame is not what came out
        if i:
            assert psnr_db(d.image, _scene(i - 1)) < psnr_db(d.image, img) - 3


def test_rgba_input_and_forced_keyframe():
    enc = Encoder(64, 32, bitrate_mbps=5, clock=_fake_clock())
    img = np.dstack([_scene(0, 64, 32), np.full((32, 64), 255, np.uint8)])
    assert enc.encode(img).keyframe
    assert not enc.encode(img).keyframe
    k = enc.encode(img, keyframe=True)
    assert k.keyframe
    # a fresh decoder starts at the forced keyframe alone
    assert psnr_db(Decoder(clock=_fake_clock()).decode(k.data).image, img) > 30


@pytest.mark.parametrize("slices", [1, 4])
def test_slices_are_x264_slices(slices):
    enc = Encoder(64, 64, bitrate_mbps=10, slices=slices, clock=_fake_clock())
    for i in range(3):
        assert slice_count(enc.encode(_scene(i)).data) == slices


def test_bitrate_sets_the_frame_size():
    sizes = {}
    for mbps in (0.2, 20):
        enc = Encoder(64, 64, bitrate_mbps=mbps, rate_hz=60, clock=_fake_clock())
        noise = np.random.default_rng(1)
        frames = [enc.encode(noise.integers(0, 256, (64, 64, 3), dtype=np.uint8)) for _ in range(8)]
        sizes[mbps] = np.mean([len(f.data) for f in frames[1:]])
    # 0.2 Mbit/s at 60 Hz is ~417 bytes a frame; 20 Mbit/s lets noise take far more
    assert sizes[0.2] < 1500 < sizes[20]


def test_psnr_closed_form_and_controls():
    a = np.full((8, 8, 3), 100, np.uint8)
    b = a + 5
    assert psnr_db(a, b) == pytest.approx(20 * math.log10(255 / 5))
    assert psnr_db(a, a) == 100.0
    c = np.dstack([b, np.zeros((8, 8), np.uint8)])      # alpha is ignored
    assert psnr_db(a, c) == pytest.approx(20 * math.log10(255 / 5))
    with pytest.raises(CodecError):
        psnr_db(a, np.zeros((4, 8, 3), np.uint8))


def test_bad_sizes_and_corrupt_packets_are_codec_errors():
    clock = _fake_clock()
    for w, h in ((63, 64), (64, 0), (64, 9000)):
        with pytest.raises(CodecError):
            Encoder(w, h, bitrate_mbps=1, clock=clock)
    with pytest.raises(CodecError):
        Encoder(64, 64, bitrate_mbps=1, slices=0, clock=clock)
    with pytest.raises(CodecError):
        Encoder(64, 64, bitrate_mbps=float("nan"), clock=clock)
    enc = Encoder(64, 64, bitrate_mbps=1, clock=clock)
    with pytest.raises(CodecError):
        enc.encode(np.zeros((64, 64, 3), np.float32))
    with pytest.raises(CodecError):
        enc.encode(np.zeros((32, 64, 3), np.uint8))
    dec = Decoder(clock=clock)
    with pytest.raises(CodecError):
        dec.decode(b"\x00\x00\x01\x65" + bytes(range(256)) * 4)
    # still usable: a keyframe decodes afterwards
    assert dec.decode(enc.encode(_scene(0)).data).image.shape == (64, 64, 3)
