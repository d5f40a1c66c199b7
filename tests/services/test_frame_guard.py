"""FrameGuard: stamps that go back or repeat, frozen images, dropped frames; and the
skeleton node publishing nothing for a refused frame (so the supervisor's input goes
stale) while counting it in the heartbeat."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from bus import InMemoryBus
from bus.messages import FoxgloveTime, RawImage
from services.runtime import FrameGuard, FrameGuardSettings
from tools.bench.skeleton_evaluate import CAMERA

from ..skeleton_node import skeleton_node

MS = 1_000_000
PERIOD_NS = 33 * MS


def test_good_frames_pass_and_gaps_count_as_drops() -> None:
    g = FrameGuard(0.033)
    assert g.check(0, b"a").ok
    assert g.check(PERIOD_NS, b"b").ok
    v = g.check(5 * PERIOD_NS, b"c")  # three frames missing
    assert v.ok and v.dropped == 3 and g.dropped == 3
    assert g.total_rejected == 0


def test_stamps_that_go_back_or_repeat_are_refused() -> None:
    g = FrameGuard(0.033)
    assert g.check(10 * PERIOD_NS, b"a").ok
    v = g.check(5 * PERIOD_NS, b"b")
    assert not v.ok and v.problem.startswith("stamp went back")
    assert not g.check(10 * PERIOD_NS, b"c").ok
    assert g.rejected == {"stamp went back": 1, "stamp repeated": 1}
    assert g.check(11 * PERIOD_NS, b"d").ok  # the stream recovers by itself


def test_a_repeated_image_is_a_freeze_unless_repeats_are_allowed() -> None:
    strict = FrameGuard(0.033)
    assert strict.check(0, b"x").ok
    assert strict.check(PERIOD_NS, b"x").problem == "frozen"
    assert strict.check(2 * PERIOD_NS, b"x").problem == "frozen"
    assert strict.check(3 * PERIOD_NS, b"y").ok
    assert strict.rejected == {"frozen": 2}
    lenient = FrameGuard(0.033, FrameGuardSettings(max_identical_frames=2))
    verdicts = [lenient.check(k * PERIOD_NS, b"x").ok for k in range(5)]
    assert verdicts == [True, True, True, False, False]
    off = FrameGuard(0.033, FrameGuardSettings(max_identical_frames=-1))
    assert all(off.check(k * PERIOD_NS, b"x").ok for k in range(5))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 50), st.sampled_from([b"a", b"b", b"c"])), max_size=40))
def test_an_accepted_frame_is_always_newer_than_every_frame_before(frames) -> None:  # type: ignore[no-untyped-def]
    g = FrameGuard(0.033)
    newest = -1
    previous: bytes | None = None
    for k, data in frames:
        stamp = k * PERIOD_NS
        v = g.check(stamp, data)
        if v.ok:
            assert stamp > newest and data != previous
            newest, previous = stamp, data
        else:
            assert v.problem


def _frame(stamp_ns: int, depth_mm: np.ndarray) -> RawImage:
    h, w = depth_mm.shape
    return RawImage(
        stamp_ns=stamp_ns,
        timestamp=FoxgloveTime.from_ns(stamp_ns),
        width=w,
        height=h,
        encoding="16UC1",
        step=2 * w,
        data=depth_mm.astype("<u2").tobytes(),
    )


def test_the_skeleton_node_publishes_nothing_for_refused_frames() -> None:
    bus = InMemoryBus("t")
    node = skeleton_node(bus)
    key = bus.key("camera/cam0/depth")
    rng = np.random.default_rng(0)
    k = CAMERA.depth

    def noisy() -> np.ndarray:
        return (3000 + rng.integers(-5, 6, size=(k.height, k.width))).astype(np.uint16)

    published = 0
    for i in range(12):  # learning the background, then tracking (nobody in view)
        published += len(node.on_message(key, _frame((i + 1) * PERIOD_NS, noisy())))
    assert published == 3  # one message per frame from the one that completes learning
    frozen = noisy()
    assert len(node.on_message(key, _frame(13 * PERIOD_NS, frozen))) == 1
    assert node.on_message(key, _frame(14 * PERIOD_NS, frozen)) == ()
    assert node.on_message(key, _frame(2 * PERIOD_NS, noisy())) == ()  # stamp went back
    assert node.bus.rejects.counts() == {key: 2}
    assert node.status()[0] == "degraded" and "frozen" in node.status()[1]
    assert len(node.on_message(key, _frame(20 * PERIOD_NS, noisy()))) == 1
    assert node.guard.dropped == 5
