"""warp.stream.link: the emulated link on a fake clock."""

import numpy as np
import pytest

from warp.errors import WarpError
from warp.stream.link import Link, LinkSpec


def test_delay_holds_each_message_exactly():
    link = Link(LinkSpec.from_ms(20, 0, 0), np.random.default_rng(0))
    assert link.send(1_000, "a") == 20_001_000
    assert link.send(5_000, "b") == 20_005_000
    assert link.due(20_000_999) == []
    assert link.next_release_ns() == 20_001_000
    assert link.due(20_005_000) == [(20_001_000, "a"), (20_005_000, "b")]
    assert len(link) == 0


def test_jitter_is_bounded_and_keeps_order():
    link = Link(LinkSpec.from_ms(10, 4, 0), np.random.default_rng(1))
    t = np.arange(2000) * 1_000_000
    rel = np.array([link.send(int(x), i) for i, x in enumerate(t)])
    d = rel - t
    assert np.all(np.diff(rel) >= 0)                    # a stream keeps its order (1 ms apart: held behind)
    assert d.min() >= 6_000_000 and d.max() <= 14_000_000
    sparse = Link(LinkSpec.from_ms(10, 4, 0), np.random.default_rng(2))   # 10 ms apart: never held behind
    t = np.arange(2000) * 10_000_000
    d = np.array([sparse.send(int(x), 0) for x in t]) - t
    assert d.min() >= 6_000_000 and d.max() <= 14_000_000
    assert abs(np.median(d) - 10_000_000) < 300_000 and d.std() > 2_000_000    # uniform +-4 ms: sd 2.3 ms
    # negative control: without jitter every delay is exactly 10 ms
    plain = Link(LinkSpec.from_ms(10, 0, 0), np.random.default_rng(1))
    assert {plain.send(int(x), 0) - int(x) for x in t[:50]} == {10_000_000}


def test_loss_rate_and_seed():
    runs = []
    for _ in range(2):
        link = Link(LinkSpec.from_ms(0, 0, 0.1), np.random.default_rng(5))
        runs.append([link.send(i, i) is None for i in range(5000)])
        assert link.lost == sum(runs[-1]) and link.sent == 5000
    assert runs[0] == runs[1]                           # the same seed, the same losses
    assert 0.085 < np.mean(runs[0]) < 0.115
    assert not any(Link(LinkSpec(), np.random.default_rng(5)).send(i, i) is None for i in range(100))


@pytest.mark.parametrize("args", [(-1, 0, 0), (0, float("nan"), 0), (0, 0, 1.0), (0, 0, -0.1), (20_000, 0, 0)])
def test_bad_link_options(args):
    with pytest.raises(WarpError):
        LinkSpec.from_ms(*args)
