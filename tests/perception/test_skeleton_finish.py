"""A frame's gestures and background update can wait until its skeletons are out
(``step(..., defer_finish=True)`` then ``finish()``, as the node does): the same
skeletons, the same gesture events with their own stamps, the same background,
whether they run inside ``step``, after it, or are left to the next ``step``."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from bus import InMemoryBus
from bus.messages import GestureEvent, RawImage, Skeletons
from perception.skeleton.core import SkeletonFrame
from perception.skeleton.gestures import GestureEventData
from tools.bench.skeleton_evaluate import depth_of

from ..skeleton_node import (
    recorded_people_frames,
    run_node_on_frames,
    skeleton_node,
    tracker_core,
)


@pytest.fixture(scope="module")
def frames() -> list[RawImage]:
    # Two recorded people; one places at about 4.9 s (seed 3).
    return recorded_people_frames(5.5)


def _key(e: GestureEventData) -> tuple[object, ...]:
    return (e.stamp_ns, e.track_id, e.gesture, e.hand, e.position_m, e.elbow_angle_deg)


def _same_people(a: SkeletonFrame, b: SkeletonFrame) -> None:
    assert [p.track_id for p in a.people] == [p.track_id for p in b.people]
    for p, q in zip(a.people, b.people, strict=True):
        np.testing.assert_array_equal(p.positions_m, q.positions_m)
        np.testing.assert_array_equal(p.covariances_m2, q.covariances_m2)
        np.testing.assert_array_equal(p.confidence, q.confidence)


def test_finishing_after_the_frame_or_at_the_next_changes_nothing(frames) -> None:  # type: ignore[no-untyped-def]
    inside, after, next_step = tracker_core(), tracker_core(), tracker_core()
    events: dict[str, list[tuple[object, ...]]] = {"inside": [], "after": [], "next": []}
    learned: np.ndarray | None = None
    for msg in frames:
        tracking = after.background.ready  # else the frame is one of those it learns on
        if tracking and learned is None:
            assert inside.background.depth_m is not None
            learned = inside.background.depth_m.copy()
        a = inside.step(msg.stamp_ns, depth_of(msg))
        b = after.step(msg.stamp_ns, depth_of(msg), defer_finish=True)
        c = next_step.step(msg.stamp_ns, depth_of(msg), defer_finish=True)
        assert not inside.unfinished
        assert b.events == [] and b.stage_s["gestures"] == 0.0
        assert after.unfinished == tracking
        events["inside"] += [_key(e) for e in a.events]
        events["after"] += [_key(e) for e in after.finish()]
        assert not after.unfinished and after.finish() == []  # once only
        events["next"] += [_key(e) for e in c.events]  # the frame before's, carried
        _same_people(a, b)
        _same_people(a, c)
        # The background moved the same way (c's by its next step: compared after it).
        np.testing.assert_array_equal(inside.background.depth_m, after.background.depth_m)
        after.refine(), inside.refine(), next_step.refine()
    events["next"] += [_key(e) for e in next_step.finish()]
    np.testing.assert_array_equal(inside.background.depth_m, next_step.background.depth_m)
    # The run must hold gestures and background updates, or this compares nothing.
    assert len(events["inside"]) >= 1
    assert learned is not None and np.sum(inside.background.depth_m != learned) > 100
    assert events["after"] == events["inside"] == events["next"]


def test_the_node_publishes_a_frames_gestures_after_its_skeletons(frames) -> None:  # type: ignore[no-untyped-def]
    bus = InMemoryBus("t")
    node = skeleton_node(bus, heartbeat_period_s=0.05)
    order: list[tuple[str, int]] = []  # (what, stamp) in publication order
    lock = threading.Lock()

    def record(what: str, stamp_ns: int) -> None:
        with lock:
            order.append((what, stamp_ns))

    bus.subscribe(bus.key("human/skeletons"), Skeletons, lambda _k, m: record("sk", m.stamp_ns))
    bus.subscribe(
        bus.key("human/gestures"), GestureEvent, lambda _k, m: record("gesture", m.stamp_ns)
    )
    run_node_on_frames(
        node, bus, frames, lambda: not node.core.unfinished, "the last frame's gestures"
    )
    reference = tracker_core()
    expected = [e.stamp_ns for m in frames for e in reference.step(m.stamp_ns, depth_of(m)).events]
    gestures = [(i, s) for i, (what, s) in enumerate(order) if what == "gesture"]
    assert gestures and expected  # or this compares nothing
    if not node.hypotheses.abandoned:
        # Every frame's other hypotheses were tried (none dropped because the machine
        # was busy, which is by design): the node's gestures are the core's own.
        assert [s for _, s in gestures] == expected
    for i, stamp in gestures:
        # Right after its own frame's skeletons, before the next frame's.
        last_skeletons = max(j for j in range(i) if order[j][0] == "sk")
        assert order[last_skeletons][1] == stamp
    assert node.events == len(gestures)
