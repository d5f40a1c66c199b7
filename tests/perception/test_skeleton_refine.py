"""The tracker's other hypotheses (arms re-seeded, the body fitted afresh) are tried
after a frame's skeletons are out: the same skeletons whether the caller runs them
after publishing (the node) or leaves them to the next ``step``."""

from __future__ import annotations

import os
import sys
import threading
import time

import numpy as np
import pytest

from bus import InMemoryBus
from bus.messages import RawImage, Skeletons
from tools.bench.skeleton_evaluate import depth_of

from ..conftest import wait_until
from ..skeleton_node import (
    recorded_people_frames,
    run_node_on_frames,
    skeleton_node,
    tracker_core,
)


@pytest.fixture(scope="module")
def frames() -> list[RawImage]:
    return recorded_people_frames(2.5)


def test_refining_after_the_frame_changes_no_skeleton(frames) -> None:  # type: ignore[no-untyped-def]
    inside, after = tracker_core(), tracker_core()
    moved_inside = 0
    for msg in frames:
        a = inside.step(msg.stamp_ns, depth_of(msg))
        b = after.step(msg.stamp_ns, depth_of(msg))
        assert b.stage_s["refine"] == 0.0  # nothing left over for the frame's latency
        moved_inside += a.stage_s["refine"] > 0
        after.refine()
        assert after.pending_hypotheses == 0
        assert [p.track_id for p in a.people] == [p.track_id for p in b.people]
        for p, q in zip(a.people, b.people, strict=True):
            np.testing.assert_array_equal(p.positions_m, q.positions_m)
            np.testing.assert_array_equal(p.covariances_m2, q.covariances_m2)
    # The run must have had hypotheses to try, and some must have won, or this
    # compares nothing.
    assert moved_inside > 5
    assert after.hypotheses_tried == inside.hypotheses_tried > 5
    assert after.hypotheses_kept == inside.hypotheses_kept > 0


def test_the_node_tries_the_hypotheses_once_the_skeletons_are_out(frames) -> None:  # type: ignore[no-untyped-def]
    bus = InMemoryBus("t")
    node = skeleton_node(bus, heartbeat_period_s=0.05)
    # At each skeleton message, the hypotheses of its frame are still to come.
    pending_at_publish: list[int] = []
    bus.subscribe(
        bus.key("human/skeletons"),
        Skeletons,
        lambda _k, _m: pending_at_publish.append(node.core.pending_hypotheses),
    )
    # Count what was taken and what was fitted, on whichever thread: on a busy machine
    # a batch that ends after the next frame's bound is fitted but its result dropped
    # (the core's ``hypotheses_tried`` counts only results applied), so that count
    # depends on the machine's load, and what is fitted does not.
    take, tried = node.core.take_hypotheses, node.core.try_hypotheses
    taken: list[int] = []
    fitted: list[tuple[int, int]] = []

    def counted_take():  # type: ignore[no-untyped-def]
        batch = take()
        taken.append(len(batch))
        return batch

    def counted_try(batch):  # type: ignore[no-untyped-def]
        outcomes = tried(batch)
        fitted.append((len(batch), sum(o.tried for o in outcomes)))
        return outcomes

    node.core.take_hypotheses = counted_take  # type: ignore[method-assign]
    node.core.try_hypotheses = counted_try  # type: ignore[method-assign]
    run_node_on_frames(
        node, bus, frames, lambda: node.core.pending_hypotheses == 0, "the last hypotheses"
    )
    wait_until(lambda: not node.hypotheses.busy, 10, "the hypotheses thread to end its job")
    assert any(n > 0 for n in pending_at_publish)
    # Every person's hypotheses the frames scheduled were fitted, and enough of them
    # to have run the fits (the same frames fit 9-10 in line).
    assert sum(taken) == sum(n for n, _ in fitted) > 5
    assert sum(f for _, f in fitted) > 5
    assert node.core.hypotheses_tried <= sum(f for _, f in fitted)
    # They ran on the thread of the service's settings: nice +10, not SCHED_IDLE (Linux;
    # a starved SCHED_IDLE thread holding the interpreter lock stalls the tracker).
    if sys.platform.startswith("linux"):
        base = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        assert node.hypotheses.thread_nice == min(19, base + node.settings.hypotheses_nice)
        assert node.hypotheses.thread_sched_idle is node.settings.hypotheses_sched_idle is False


def test_millimetres_with_their_scale_track_as_metres_do(frames) -> None:  # type: ignore[no-untyped-def]
    # The node hands over the 16UC1 millimetres and 0.001 (only the stride grid is
    # converted); evaluations hand over metres. The skeletons must not differ.
    from sensors.camera_frames import depth_mm

    metres, mm = tracker_core(), tracker_core()
    tracked = 0
    for msg in frames:
        a = metres.step(msg.stamp_ns, depth_of(msg))
        b = mm.step(msg.stamp_ns, depth_mm(msg), 1e-3)
        assert a.foreground_px == b.foreground_px
        for p, q in zip(a.people, b.people, strict=True):
            # mm / 1000 (metres) and mm * 0.001 (the node's) differ in a depth's last
            # bit, which the fit's iterations carry to ~1e-11 m on some frames.
            np.testing.assert_allclose(p.positions_m, q.positions_m, rtol=0, atol=1e-9)
        tracked += len(a.people)
    assert tracked > 20


def test_a_starved_hypotheses_thread_holds_neither_the_frames_nor_the_stop(frames) -> None:  # type: ignore[no-untyped-def]
    # A busy machine can starve the SCHED_IDLE thread for as long as it stays busy: a
    # job that never ends stands in for it. The node must go on publishing skeletons
    # (each frame waits its bound, then starts from the tracked fit) and stop at once.
    bus = InMemoryBus("t")
    node = skeleton_node(bus, heartbeat_period_s=0.05)
    never = threading.Event()
    tried = node.core.try_hypotheses
    calls: list[int] = []

    def starved(batch):  # type: ignore[no-untyped-def]
        calls.append(len(batch))
        if len(calls) == 1:
            never.wait(60)
        return tried(batch)

    node.core.try_hypotheses = starved  # type: ignore[method-assign]
    published: list[int] = []
    bus.subscribe(bus.key("human/skeletons"), Skeletons, lambda _k, m: published.append(m.stamp_ns))
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
    thread.start()
    try:
        for i, msg in enumerate(frames):
            bus.publish(bus.key("camera/cam0/depth"), msg)
            deadline = time.monotonic() + 10
            while node.core.frames < i + 1 and time.monotonic() < deadline:
                time.sleep(0.005)
            assert node.core.frames == i + 1, f"frame {i} was not tracked: the node is held"
    finally:
        stop.set()
        thread.join(10)
        never.set()
    assert not thread.is_alive(), "the node did not stop while its hypotheses thread was held"
    assert calls[:1] and node.hypotheses.abandoned >= 1
    # While the starved batch holds the thread, later batches are tried on the node's
    # own thread instead (not queued, not lost): their hypotheses keep the arms right.
    assert node.hypotheses_inline > 0
    assert node.core.hypotheses_tried > 5
    # Every frame from the one that completes the background's learning was published.
    assert len(published) == len(frames) - node.core.background.settings.learn_frames + 1
