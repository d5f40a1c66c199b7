"""The skeleton tracker end to end: accuracy on a short simulated run against the truth,
the real URFD depth frames, the real MSRC-12 gesture streams, and the node through its
run loop on the in-memory bus."""

from __future__ import annotations

import threading

import msgspec
import numpy as np
import pytest

from bus import InMemoryBus
from bus.codec import Codec
from bus.messages import FoxgloveTime, GestureEvent, JointState, RawImage, Skeletons
from configs import CONFIGS_DIR
from perception.skeleton.body_model import KINECT_V1
from perception.skeleton.core import TrackerSettings
from sim.engine import CellSim
from sim.run import run
from sim.scene import PersonSpec
from tools.bench.gesture_evaluate import gestures_on_recording
from tools.bench.real_depth_evaluate import run_on_real
from tools.bench.skeleton_evaluate import CAMERA, HANDS, _settings, run_on_sim, sim_people

from ..conftest import SHARED_DATA, wait_until
from ..skeleton_node import skeleton_node

needs_data = pytest.mark.skipif(
    not SHARED_DATA.is_dir(), reason=f"real data folder {SHARED_DATA} is absent"
)
V1 = TrackerSettings(body=KINECT_V1)


@needs_data
def test_accuracy_on_a_short_simulated_run() -> None:
    acc = run_on_sim(CONFIGS_DIR, sim_people(SHARED_DATA, 1), 3.0, V1)
    assert acc.matched == acc.expected > 50
    per_joint = acc.per_joint()
    print({k: round(v, 3) for k, v in per_joint.items()})
    assert acc.mpjpe() < 0.05 and acc.mpjpe(HANDS) < 0.10, per_joint
    assert per_joint["spine_base"] < 0.03  # the Kinect v1 pelvis (KINECT_V1)


def test_the_body_keeps_up_with_a_fast_walker_when_frames_are_dropped() -> None:
    # A fresh-clone demo run under load: the tracker processed few frames while the
    # person walked in at 0.9 m/s, the fit lost its points and the body stayed 2 m
    # behind for 12 s. The body now moves with its blob (0.185 m before, 0.043 after).
    walker = PersonSpec(
        recording="",
        start_xy_m=(3.4, 0.1),
        end_xy_m=(1.3, 0.1),
        speed_m_s=0.9,
        pause_s=5.0,
        start_s=1.5,
        track_id=1,
    )
    acc = run_on_sim(
        CONFIGS_DIR, (walker,), 5.0, V1, seed=0, drop_fraction=0.6, learn_background=True
    )
    assert acc.expected > 30
    assert acc.matched == acc.expected, (acc.matched, acc.expected)
    assert acc.mpjpe() < 0.08, acc.per_joint()


def test_a_person_who_walks_out_of_view_and_back_keeps_their_track_id() -> None:
    # Out of the camera's side for about 2 s (the track is dropped after 0.5 s), back
    # where they left: the same id (the AR overlay keeps a part held by that id).
    walker = PersonSpec(
        recording="",
        start_xy_m=(2.0, 0.3),
        end_xy_m=(2.0, 2.9),
        speed_m_s=1.5,
        pause_s=0.6,
        track_id=1,
    )

    def ids(settings: TrackerSettings) -> tuple[set[int], set[int], int]:
        acc = run_on_sim(CONFIGS_DIR, (walker,), 4.6, settings, keep_frames=True, warmup_s=0.0)
        before = {p.track_id for f in acc.results if f.stamp_ns < 0.8e9 for p in f.people}
        after = {p.track_id for f in acc.results if f.stamp_ns > 4.0e9 for p in f.people}
        gone = sum(not f.people for f in acc.results if 0.8e9 <= f.stamp_ns <= 4.0e9)
        return before, after, gone

    before, after, gone = ids(V1)
    assert gone > 30, gone  # out of view for over a second
    assert len(before) == 1 and after == before, (before, after)
    off = msgspec.structs.replace(V1, people=msgspec.structs.replace(V1.people, reid_s=0.0))
    before, after, _ = ids(off)
    assert len(before) == 1 and len(after) == 1 and after != before  # a new id without it


@needs_data
def test_real_depth_frames_person_found_and_plausible() -> None:
    r = run_on_real(SHARED_DATA / "urfd_fall01_cam0_depth")
    print(r)
    assert r.frames == 98
    assert r.detected == r.frames  # the first frame too: the whole body is in view
    # The figures repeat from run to run (the floor's RANSAC is seeded); a frame or two
    # of the fall (from frame ~70) with the head below the neck would still be plausible.
    assert r.plausible >= r.detected - 2
    assert r.events_walking == 0  # walking fires no gesture (the fall may)
    assert max(r.bone_cv.values()) < 0.10
    assert 0.5 < r.camera_height_m < 2.0


@needs_data
def test_real_gesture_streams_fire_place_on_lifted_arms() -> None:
    for name in ("P1_1_1_p06.csv", "P1_1_1_p19.csv", "P1_1_1_p22.csv"):
        sc = gestures_on_recording(SHARED_DATA / "msrc12_kinectv1" / name)
        assert sc.labelled == 10
        assert sc.precision >= 0.95 and sc.recall >= 0.95, (name, sc.precision, sc.recall)
    # p21 lifts with the elbows bent (neither gesture): the held arm sweeping down
    # through 90 deg no longer fires a take each time.
    sc = gestures_on_recording(SHARED_DATA / "msrc12_kinectv1" / "P1_1_1_p21.csv")
    assert sc.labelled == 0 and sc.false_positive <= 3, sc.events


@pytest.fixture(scope="module")
def recorded():  # type: ignore[no-untyped-def]
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder {SHARED_DATA} is absent")
    # The person comes in through the far wall after the node has learned the empty cell.
    walker = msgspec.structs.replace(
        sim_people(SHARED_DATA, 1)[0], start_xy_m=(6.0, 0.0), end_xy_m=(1.8, 0.0), speed_m_s=1.5
    )
    sim = CellSim(_settings((walker,), 0), CONFIGS_DIR)
    return list(run(sim, 2.5) or [])


def test_node_tracks_people_through_its_run_loop(recorded) -> None:  # type: ignore[no-untyped-def]
    bus = InMemoryBus("t")
    node = skeleton_node(bus, heartbeat_period_s=0.05)
    got: list[Skeletons] = []
    bus.subscribe(bus.key("human/skeletons"), Skeletons, lambda _k, m: got.append(m))
    bus.subscribe(bus.key("human/gestures"), GestureEvent, lambda _k, m: None)
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
    thread.start()
    truth: dict[int, Skeletons] = {}
    frames = 0
    try:
        wait_until(lambda: any("health/skeleton" in s.key for s in bus.published), 5, "up")
        for o in recorded:
            if o.stream == "sim/truth/skeletons":
                truth[o.msg.stamp_ns] = o.msg
            elif o.stream in ("camera/cam0/depth", "camera/cam0/camera_info") or (
                o.stream == "robot/joint_state"
            ):
                if o.stream.endswith("depth"):
                    frames += 1
                    # One frame at a time: the inbox keeps only the newest few per key.
                    wait_until(lambda n=frames - 1: node.core.frames >= n, 10, f"frame {frames}")
                bus.publish(bus.key(o.stream), o.msg)
        wait_until(lambda: node.core.frames >= frames, 10, "the last frame")
    finally:
        stop.set()
        thread.join(5)
    tracked = [m for m in got if m.people]
    assert tracked, "nobody tracked"
    last = tracked[-1]
    j = {x.name: x for x in last.people[0].joints}
    gt = {x.name: np.array(x.position_m) for x in truth[last.stamp_ns].people[0].joints}
    assert np.linalg.norm(np.array(j["head"].position_m) - gt["head"]) < 0.1
    assert len(j["head"].covariance_m2) == 9 and 0 <= j["head"].confidence <= 1
    assert last.frame_id == "base"
    codec = Codec()
    assert codec.decode(codec.encode(last), Skeletons) == last


def test_bad_frames_are_counted_and_the_node_carries_on() -> None:
    bus = InMemoryBus("t")
    node = skeleton_node(bus)
    key = bus.key("camera/cam0/depth")
    small = RawImage(
        stamp_ns=1,
        timestamp=FoxgloveTime.from_ns(1),
        width=2,
        height=2,
        encoding="16UC1",
        step=4,
        data=bytes(8),
    )
    assert node.on_message(key, small) == ()
    bad = JointState(stamp_ns=2, names=("a",), position_rad=(0.0,))
    assert node.on_message(bus.key("robot/joint_state"), bad) == ()
    assert bus.rejects.counts() == {key: 1, bus.key("robot/joint_state"): 1}
    assert node.status()[0] == "degraded"


def test_a_depth_image_with_padded_rows_is_tracked_like_an_unpadded_one() -> None:
    # ``step`` may exceed width * 2 (row padding); the node read the bytes as if it
    # could not, and a padded frame made it raise.
    bus = InMemoryBus("t")
    node = skeleton_node(bus)
    k = CAMERA.depth
    rng = np.random.default_rng(1)
    mm = rng.integers(500, 4000, (k.height, k.width)).astype("<u2")
    pad = 6
    rows = np.zeros((k.height, 2 * k.width + pad), np.uint8)
    rows[:, : 2 * k.width] = mm.view(np.uint8).reshape(k.height, -1)
    key = bus.key("camera/cam0/depth")
    for i in range(12):  # learning the background, then tracking
        # Off the stride grid, a pixel changes (the frame guard refuses frozen images).
        rows[1, 2:4] = np.frombuffer(np.uint16(1000 + i).astype("<u2").tobytes(), np.uint8)
        msg = RawImage(
            stamp_ns=(i + 1) * 66_000_000,
            timestamp=FoxgloveTime.from_ns((i + 1) * 66_000_000),
            width=k.width,
            height=k.height,
            encoding="16UC1",
            step=2 * k.width + pad,
            data=rows.tobytes(),
        )
        node.on_message(key, msg)
    assert node.core.frames == 12 and node.core.background.ready
    assert node.core.background.depth_m is not None
    s = node.core.s.stride
    np.testing.assert_allclose(node.core.background.depth_m, mm[::s, ::s] / 1000.0)
    node.close()
