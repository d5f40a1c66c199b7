"""Skeleton tracker core pieces: background, foreground without the robot, blobs and
tracks, the body fit, joint filters, gestures."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kinematics.body import BONES, standing_pose
from perception.skeleton.background import BackgroundModel, BackgroundSettings
from perception.skeleton.blob_kernels import footprint_margin_px
from perception.skeleton.body_fit import fit_body
from perception.skeleton.body_model import (
    MODEL_JOINTS,
    PARENT,
    BodySettings,
    girdle_directions,
    limit_girdle,
    template_pose,
    tree_lengths,
)
from perception.skeleton.extremities import geodesic_extremities, reseed_arms
from perception.skeleton.foreground import foreground_points
from perception.skeleton.gestures import GestureDetector, GestureSettings
from perception.skeleton.joint_filter import JointFilter, JointFilterSettings
from perception.skeleton.people import BlobTracker, PeopleSettings, find_blobs
from sensors.depth_error import point_covariance
from sensors.pinhole import Intrinsics
from sim.people import Walk
from sim.scene import CameraSpec
from tools.bench.gesture_evaluate import gestures_on_scripted, score_events

K = Intrinsics(width=64, height=48, fx=58.0, fy=58.0, cx=31.5, cy=23.5)
#: A Kinect v1 looking along +x from 3 m behind the origin: (depth_T_base, intrinsics).
_CAM = CameraSpec(name="c", look_from_m=(-3.0, 0.0, 1.0), look_at_m=(2.0, 0.0, 0.9))
VIEW = (np.linalg.inv(_CAM.base_T_depth()), _CAM.depth)


def test_background_detects_nearer_pixels_beyond_the_noise_and_forgets_a_leaver() -> None:
    rng = np.random.default_rng(0)
    s = BackgroundSettings(learn_frames=5, reveal_frames=3)
    bg = BackgroundModel((48, 64), s)
    wall = np.full((48, 64), 3.0)
    person = wall.copy()
    person[10:30, 20:30] = 2.0  # someone stands there while it learns
    for _ in range(5):
        bg.learn(person + rng.normal(0, 1.425e-3 * 9, person.shape))
    assert bg.ready
    noisy = wall + rng.normal(0, 1.425e-3 * 9, wall.shape)
    assert not bg.foreground(noisy).any()  # noise is not change; neither is what went away
    for _ in range(3):
        bg.update(noisy, np.zeros((48, 64), bool))
    back = person.copy()
    back[0:5, 0:5] = 0.0  # missing depth is never foreground
    fg = bg.foreground(back)
    assert fg[10:30, 20:30].all() and fg.sum() == 200


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), stride=st.integers(2, 4))
def test_a_background_on_the_stride_grid_is_the_full_model_there(seed: int, stride: int) -> None:
    # The tracker models only the pixels it reads; each pixel is on its own, so the
    # grid's must behave exactly as the full model's do, through learning, change
    # detection, reveals and fills.
    rng = np.random.default_rng(seed)
    s = BackgroundSettings(learn_frames=3, reveal_frames=2, fill_frames=3)
    full, grid = BackgroundModel((48, 64), s), BackgroundModel((48, 64), s, stride)
    assert grid.grid_shape == (-(-48 // stride), -(-64 // stride))
    for frame in range(12):
        depth = rng.uniform(0.5, 4.0, (48, 64))
        depth[rng.random((48, 64)) < 0.1] = 0.0
        depth[rng.random((48, 64)) < 0.05] = np.nan
        if frame < 3:
            full.learn(depth)
            grid.learn(depth)
            continue
        want = full.foreground(depth)
        got = grid.foreground(depth)
        np.testing.assert_array_equal(got, want[::stride, ::stride])
        protect = rng.random((48, 64)) < 0.2
        full.update(depth, protect)
        grid.update(depth, protect[::stride, ::stride].copy())
        assert full.depth_m is not None and grid.depth_m is not None
        np.testing.assert_array_equal(grid.depth_m, full.depth_m[::stride, ::stride])


def test_a_mask_off_the_stride_grid_is_refused() -> None:
    depth = np.full((48, 64), 2.0)
    with pytest.raises(ValueError, match=r"mask is \(48, 64\), the stride-2 grid of 48x64"):
        foreground_points(depth, np.ones((48, 64), bool), K, np.eye(4), stride=2)
    grid = np.full((24, 32), 2.0)
    with pytest.raises(ValueError, match=r"mask is \(48, 64\), the depth grid is \(24, 32\)"):
        foreground_points(grid, np.ones((48, 64), bool), K, np.eye(4), 2, depth_on_grid=True)
    # The background takes whole images or their grid, nothing else.
    model = BackgroundModel((48, 64), BackgroundSettings(learn_frames=1), 2)
    with pytest.raises(ValueError, match=r"depth image is \(30, 40\), the camera is \(48, 64\)"):
        model.learn(np.ones((30, 40)))
    assert model.learn(grid) and model.depth_m is not None and model.depth_m.shape == (24, 32)


def test_robot_capsules_are_cut_out_of_the_foreground() -> None:
    depth = np.full((48, 64), 2.0)
    mask = np.ones((48, 64), bool)
    base_T_cam = np.eye(4)
    all_pts = foreground_points(depth, mask, K, base_T_cam, stride=1)
    assert len(all_pts.points_m) == 48 * 64 and all_pts.robot_pixels == 0
    p0, p1 = np.array([[-0.3, 0.0, 2.0]]), np.array([[0.3, 0.0, 2.0]])
    cut = foreground_points(depth, mask, K, base_T_cam, p0, p1, np.array([0.1]), 0.05, stride=1)
    assert cut.robot_pixels > 0
    d = np.abs(cut.points_m[:, 1])  # distance to the capsule's axis (y = 0 plane, z = 2)
    inside_x = np.abs(cut.points_m[:, 0]) <= 0.3
    assert (d[inside_x] >= 0.15 - 1e-9).all()


def _person_cloud(x: np.ndarray, rng: np.random.Generator, cam: np.ndarray) -> np.ndarray:
    """Points on the camera-facing surface of the body capsules at joints ``x``."""
    j = {n: i for i, n in enumerate(MODEL_JOINTS)}
    pts = []
    for _, a, b, r in BONES:
        pa, pb = x[j[a]], x[j[b]]
        n = max(int(np.linalg.norm(pb - pa) / 0.01), 5) * 6
        t = rng.random(n)
        dirs = rng.normal(size=(n, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        p = pa + t[:, None] * (pb - pa) + r * dirs
        centre = pa + t[:, None] * (pb - pa)
        pts.append(p[np.sum((p - centre) * (cam - centre), axis=1) > 0])
    return np.vstack(pts)


def test_body_fit_recovers_a_pose_from_the_template_and_extremities() -> None:
    rng = np.random.default_rng(1)
    cam = np.array([-2.0, 0.0, 1.3])
    truth = np.array([standing_pose()[n] for n in MODEL_JOINTS]) + np.array([0.5, 0.0, 0.0])
    # The right arm lifted sideways (in view of the camera behind the person).
    truth[MODEL_JOINTS.index("elbow_right")] += (0.0, -0.05, 0.04)
    truth[MODEL_JOINTS.index("wrist_right")] += (0.0, -0.12, 0.1)
    truth[MODEL_JOINTS.index("hand_right")] += (0.0, -0.14, 0.12)
    pts = _person_cloud(truth, rng, cam) + rng.normal(0, 0.005, (1, 3))
    x0 = template_pose(
        1.74, truth[0, :2] + (0.05, 0.03), np.array([1.0, 0.1])
    )  # faces +x like the truth
    start = np.linalg.norm(x0 - truth, axis=1).mean()
    lengths = tree_lengths(truth)
    fit = fit_body(pts, x0, lengths, cam, BodySettings(), 25)
    err = np.linalg.norm(fit.x - truth, axis=1)
    rest = [i for i, n in enumerate(MODEL_JOINTS) if n not in ("wrist_right", "hand_right")]
    assert start > 0.05 and err.mean() < 0.04 and err[rest].max() < 0.04, (start, err.round(3))
    # From the template alone the lifted hand is found only part of the way (~12 cm off).
    hand = MODEL_JOINTS.index("hand_right")
    assert 0.08 < err[hand] < 0.15
    np.testing.assert_allclose(tree_lengths(fit.x), lengths, atol=1e-9)
    assert (fit.support > 0).all()
    # Seeded on the cloud's geodesic extremities, the arm is found (on the voxel cloud
    # the tracker fits).
    pts = find_blobs(pts, PeopleSettings(min_points=10))[0][0].points_m
    ext = geodesic_extremities(pts, x0[0])
    assert np.min(np.linalg.norm(ext - truth[hand], axis=1)) < 0.08
    seeded = fit_body(pts, reseed_arms(x0, pts, lengths), lengths, cam, BodySettings(), 25)
    err2 = np.linalg.norm(seeded.x - truth, axis=1)
    assert err2[hand] < 0.06 and err2.mean() < err.mean(), err2.round(3)


def _girdle_angles_deg(x: np.ndarray, frame_of: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Each girdle bone's angle (deg) from ``ref`` in the torso frame of ``frame_of``."""
    j = {n: i for i, n in enumerate(MODEL_JOINTS)}
    u = frame_of[j["spine_shoulder"]] - frame_of[j["spine_base"]]
    u /= np.linalg.norm(u)
    across = (frame_of[j["shoulder_left"]] - frame_of[j["shoulder_right"]]) + (
        frame_of[j["hip_left"]] - frame_of[j["hip_right"]]
    )
    left = across - (across @ u) * u
    left /= np.linalg.norm(left)
    rot = np.stack([np.cross(left, u), left, u], axis=1)
    out = []
    for (c, p), d in zip(
        (
            ("shoulder_left", "spine_shoulder"),
            ("shoulder_right", "spine_shoulder"),
            ("hip_left", "spine_base"),
            ("hip_right", "spine_base"),
        ),
        ref,
        strict=True,
    ):
        bone = x[j[c]] - x[j[p]]
        cos = bone @ (rot @ d) / np.linalg.norm(bone)
        out.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.array(out)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(10.0, 60.0))
def test_girdle_limit_keeps_bones_and_turns_a_folded_shoulder_back(seed: int, lim: float) -> None:
    rng = np.random.default_rng(seed)
    j = {n: i for i, n in enumerate(MODEL_JOINTS)}
    ref = girdle_directions(BodySettings())
    x = template_pose(1.7, np.array([2.0, 0.0]), np.array([-1.0, 0.2]))
    assert np.array_equal(limit_girdle(x, ref, lim), x)  # the template is within any limit
    bent = x + rng.normal(0, 0.08, x.shape)
    out = limit_girdle(bent, ref, lim)
    np.testing.assert_allclose(tree_lengths(out), tree_lengths(bent), atol=1e-9)
    arm = [j[f"{n}_right"] for n in ("shoulder", "elbow", "wrist", "hand")]
    np.testing.assert_allclose(np.diff(out[arm], axis=0), np.diff(bent[arm], axis=0), atol=1e-12)
    before = _girdle_angles_deg(bent, bent, ref)
    after = _girdle_angles_deg(out, bent, ref)
    assert (after <= np.maximum(before, lim) + 1e-6).all() and (after <= lim + 1e-6).all()
    np.testing.assert_allclose(after[before <= lim], before[before <= lim], atol=1e-9)
    # A right shoulder folded forward onto the chest comes back out to the side.
    folded = x.copy()
    sh, ss = j["shoulder_right"], j["spine_shoulder"]
    turn = np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1.0]])
    folded[sh] = x[ss] + (x[sh] - x[ss]) @ turn
    back = limit_girdle(folded, ref, lim)
    assert _girdle_angles_deg(back, folded, ref)[1] <= lim + 1e-6
    assert _girdle_angles_deg(folded, folded, ref)[1] > 45


def test_walk_turns_round_smoothly() -> None:
    w = Walk((2.6, 0.0), (0.9, 0.0), speed_m_s=0.3, pause_s=2.0, turn_s=1.0)
    leg = 1.7 / 0.3
    yaw = [w.position(leg + 1.0 + k * 0.05)[1] for k in range(21)]  # the last 1 s of the pause
    steps = np.abs(np.diff(np.unwrap(yaw)))
    assert abs(yaw[-1] - yaw[0] - np.pi) < 1e-6 and steps.max() < np.radians(15)
    old = Walk((2.6, 0.0), (0.9, 0.0), speed_m_s=0.3, pause_s=2.0, turn_s=0.0)
    assert old.position(leg + 1.99)[1] == old.position(0.0)[1]  # turns in one step


def test_blobs_and_tracks_keep_ids_and_drop_small_or_leaving_things() -> None:
    rng = np.random.default_rng(2)

    def body(x: float, y: float) -> np.ndarray:
        return rng.uniform([x - 0.2, y - 0.2, 0.0], [x + 0.2, y + 0.2, 1.7], (4000, 3))

    small = rng.uniform([3, 3, 0], [3.1, 3.1, 0.1], (200, 3))
    s = PeopleSettings()
    tracker = BlobTracker(s)
    ids = []
    for k in range(6):
        cloud = np.vstack([body(1 + 0.05 * k, -1), body(2, 1), small])
        blobs, rejected = find_blobs(cloud, s, *VIEW)
        assert len(blobs) == 2 and rejected == 1
        tracks = tracker.step(blobs, k * 33_000_000)
        ids.append(
            sorted((round(float(t.blob.centroid_m[1])), t.track_id) for t in tracks if t.blob)
        )
    # Bodies fully in view are people from their first frame.
    assert ids[0] == ids[5] and len(ids[5]) == 2
    # Without the camera (is it cut by the image's edges?) a track waits for its second.
    waits = BlobTracker(s)
    two = find_blobs(body(2, 1), s)[0]
    assert waits.step(two, 0) == [] and len(waits.step(two, 33_000_000)) == 1
    # A short one (1 m: a person crouching, or not) waits for a second frame.
    short = BlobTracker(s)
    one_m = rng.uniform([3 - 0.2, -2.2, 0.0], [3 + 0.2, -1.8, 1.0], (3000, 3))
    got = [short.step(find_blobs(one_m, s, *VIEW)[0], k * 33_000_000) for k in range(2)]
    assert [len(g) for g in got] == [0, 1]
    # A confirmed track keeps a thin blob (too few points for a new person) near it.
    pole = np.column_stack([np.full(400, 3.0), np.full(400, -2.0), np.linspace(0, 1.5, 400)])
    thin, _ = find_blobs(pole, s, *VIEW)
    assert len(thin) == 1 and thin[0].weak
    assert [t.track_id for t in short.step(thin, 2 * 33_000_000)] == [got[1][0].track_id]
    assert BlobTracker(s).step(thin, 0) == []  # and never starts a track
    blobs, _ = find_blobs(body(2, 1), s)
    for k in range(6, 30):
        tracks = tracker.step(blobs, k * 33_000_000)
    assert [t.track_id for t in tracker.tracks] == [dict(ids[5])[1]]


def test_clustering_on_the_coarse_grid_finds_the_same_people() -> None:
    rng = np.random.default_rng(5)

    def body(x: float, y: float) -> np.ndarray:
        trunk = rng.uniform([x - 0.2, y - 0.2, 0.0], [x + 0.2, y + 0.2, 1.7], (4000, 3))
        # An arm held out sideways: a chain one coarse cell thick.
        t = rng.uniform(0.0, 0.6, 300)
        arm = np.column_stack([np.full(300, x), y + 0.2 + t, np.full(300, 1.35)])
        return np.vstack([trunk, arm + rng.normal(0, 0.01, arm.shape)])

    noise = rng.uniform([0.0, -3.0, 0.0], [4.0, 3.0, 2.0], (30, 3))  # flying pixels
    cloud = np.vstack([body(2.0, -1.0), body(2.5, 0.8), noise])
    fine = find_blobs(cloud, PeopleSettings(cluster_voxel_m=0.0))[0]
    coarse = find_blobs(cloud, PeopleSettings())[0]
    assert len(fine) == len(coarse) == 2
    for a, b in zip(
        sorted(fine, key=lambda b: b.centroid_m[1]),
        sorted(coarse, key=lambda b: b.centroid_m[1]),
        strict=True,
    ):
        assert abs(len(a.points_m) - len(b.points_m)) <= 3
        assert b.points_m[:, 1].max() > b.centroid_m[1] + 0.7  # the arm's hand is in it


def test_a_body_is_fully_in_view_only_whole_clear_of_the_edges_and_standing() -> None:
    rng = np.random.default_rng(3)
    depth_T_base = VIEW[0]

    def body(x: float, y: float, z0: float = 0.0, top: float = 1.7) -> np.ndarray:
        return rng.uniform([x - 0.2, y - 0.2, z0], [x + 0.2, y + 0.2, top], (4000, 3))

    s = PeopleSettings()
    whole = find_blobs(body(2.0, 0.0), s, *VIEW)[0]
    assert [b.full for b in whole] == [True]
    assert footprint_margin_px(whole[0].points_m, depth_T_base, VIEW[1]) > 8
    # Cut by the image's side, its feet unseen (legs behind a table), too short, or no
    # camera to tell: tracked from the second frame only.
    side = find_blobs(body(2.0, 2.75), s, *VIEW)[0]
    assert len(side) == 1 and footprint_margin_px(side[0].points_m, *VIEW) < 0
    assert not side[0].full
    assert not find_blobs(body(2.0, 0.0, z0=0.6), s, *VIEW)[0][0].full
    assert not find_blobs(body(2.0, 0.0, top=1.1), s, *VIEW)[0][0].full
    assert not find_blobs(body(2.0, 0.0), s)[0][0].full
    assert not find_blobs(body(2.0, 0.0), PeopleSettings(confirm_height_m=0.0), *VIEW)[0][0].full
    behind = np.array([[-4.0, 0.0, 1.0]])
    assert footprint_margin_px(behind, *VIEW) == -np.inf


def test_a_person_who_steps_out_of_view_and_back_keeps_their_id() -> None:
    rng = np.random.default_rng(4)
    s = PeopleSettings()

    def body(x: float, y: float, top: float = 1.7) -> list:
        pts = rng.uniform([x - 0.2, y - 0.2, 0.0], [x + 0.2, y + 0.2, top], (4000, 3))
        return find_blobs(pts, s, *VIEW)[0]

    def frames(tracker: BlobTracker, blobs: list, t0_s: float, t1_s: float) -> list[int]:
        ids: list[int] = []
        for k in range(int(t0_s * 30), int(t1_s * 30)):
            ids += [t.track_id for t in tracker.step(blobs, int(k * 1e9 / 30))]
        return ids

    def visit(back_xy: tuple[float, float], gap_s: float, top: float = 1.7) -> tuple[int, int]:
        tracker = BlobTracker(s)
        first = frames(tracker, body(2.0, 0.5), 0.0, 1.0)
        assert len(set(first)) == 1
        assert frames(tracker, [], 1.0, 1.0 + gap_s) == [] and not tracker.tracks
        again = frames(tracker, body(*back_xy, top=top), 1.0 + gap_s, 2.0 + gap_s)
        assert len(set(again)) == 1
        return first[0], again[0]

    a, b = visit((2.3, 0.7), gap_s=3.0)  # back near where they left, 3 s later
    assert a == b
    a, b = visit((2.0, -1.5), gap_s=3.0)  # someone 2 m away
    assert a != b
    a, b = visit((2.3, 0.7), gap_s=9.0)  # after reid_s
    assert a != b
    a, b = visit((2.3, 0.7), gap_s=3.0, top=1.45)  # a shorter person
    assert a != b
    # Two people in view: a new one near where one of them left gets that one's id,
    # never the id of someone still tracked.
    tracker = BlobTracker(s)
    ids = frames(tracker, body(2.0, 0.5) + body(2.0, -1.0), 0.0, 1.0)
    assert len(set(ids)) == 2
    stay = tracker.tracks[[t.blob.centroid_m[1] < 0 for t in tracker.tracks].index(True)].track_id
    frames(tracker, body(2.0, -1.0), 1.0, 3.0)
    back = frames(tracker, body(2.0, -1.0) + body(2.2, 0.3), 3.0, 4.0)
    assert sorted(set(back)) == sorted(set(ids)) and stay in back
    assert BlobTracker(PeopleSettings(reid_s=0.0)).s.reid_s == 0.0


def test_joint_filter_gives_velocities_and_unseen_joints_lose_confidence() -> None:
    f = JointFilter(2, JointFilterSettings())
    base_T_cam = np.eye(4)
    k = Intrinsics(width=640, height=480, fx=580.0, fy=580.0, cx=319.5, cy=239.5)
    for i in range(60):
        t = i / 30
        z = np.array([[0.5 * t, 0.0, 2.5], [0.0, 0.2, 2.5]])
        support = np.array([20.0, 20.0 if i < 30 else 0.0])
        f.update(int(t * 1e9), z, support, base_T_cam, k)
    np.testing.assert_allclose(f.velocities[0], [0.5, 0.0, 0.0], atol=0.05)
    c = f.confidence()
    assert c[0] > 0.9 and c[1] < 0.1
    # The fit jumping to a new hypothesis moves the filter with it, not its velocity.
    v, x = f.velocities.copy(), f.positions.copy()
    f.shift(np.array([[0.0, 0.3, 0.0], [0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(f.positions - x, [[0.0, 0.3, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(f.velocities, v)


def _numpy_measurement_covariances(
    z_m: np.ndarray, support: np.ndarray, base_T_cam: np.ndarray, k: Intrinsics
) -> np.ndarray:
    """The joint filter's measurement covariances as numpy expressions (its code before
    the compiled kernel): the reference the kernel is held to."""
    s = JointFilterSettings()
    cam_T_base = np.linalg.inv(base_T_cam)
    pc = z_m @ cam_T_base[:3, :3].T + cam_T_base[:3, 3]
    zc = np.maximum(pc[:, 2], 0.3)
    u = k.fx * pc[:, 0] / zc + k.cx
    v = k.fy * pc[:, 1] / zc + k.cy
    cov_cam = point_covariance(k, u, v, zc, s.noise_coeff_per_m)
    rot = base_T_cam[:3, :3]
    cov = rot @ cov_cam @ rot.T / np.maximum(support, 1.0)[:, None, None]
    cov += np.eye(3) * s.model_sigma_m**2
    cov[~(support >= s.min_support)] = np.eye(3) * s.unseen_sigma_m**2
    return cov


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.floats(-np.pi, np.pi),
    st.floats(0.5, 6.0),
)
def test_joint_filter_covariances_are_the_depth_models(seed: int, yaw: float, dist: float) -> None:
    rng = np.random.default_rng(seed)
    n = 21
    c, s_ = np.cos(yaw), np.sin(yaw)
    base_T_cam = np.eye(4)
    # A camera looking along its +z, turned about the base's z, ``dist`` from the origin.
    base_T_cam[:3, :3] = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]) @ np.array(
        [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]
    )
    base_T_cam[:3, 3] = (-dist * s_, -dist * c, 1.2)
    k = Intrinsics(width=640, height=480, fx=580.0, fy=575.0, cx=319.5, cy=241.0)
    z = rng.normal(size=(n, 3)) * (1.0, 1.0, 0.6) + (0.0, 0.0, 1.0)
    support = rng.choice([0.0, 1.0, 2.5, 3.0, 7.0, 40.0, np.nan], size=n)
    f = JointFilter(n, JointFilterSettings())
    f.update(10**9, z, support, base_T_cam, k)
    np.testing.assert_allclose(
        f.bank.p[:, :3, :3],
        # The first update starts each filter at its measurement, with this covariance.
        _numpy_measurement_covariances(z, support, base_T_cam, k),
        rtol=1e-12,
        atol=1e-18,
    )


def test_gestures_on_a_scripted_sequence_and_none_from_walking() -> None:
    score = gestures_on_scripted()
    assert score.precision >= 0.95 and score.recall >= 0.95, score
    assert score.labelled == 8
    # Hysteresis and debounce: one held pose, one event, however it jitters.
    det = GestureDetector(GestureSettings())
    pose = standing_pose()
    events = []
    for i in range(90):
        p = dict(pose)
        bend = np.radians(90 + 20 * np.sin(i / 3))  # crosses the entry band, not the exit
        e = p["elbow_right"]
        p["wrist_right"] = e + 0.25 * np.array([np.sin(bend), 0.0, -np.cos(bend)])
        events += det.step(int(i / 30 * 1e9), 1, p)
    assert [ev.gesture for ev in events] == ["take"]


def test_score_events_counts_right_and_wrong() -> None:
    from perception.skeleton.gestures import GestureEventData

    ev = [
        GestureEventData(int(1.0e9), 1, "take", "left", (0, 0, 0), 90.0),
        GestureEventData(int(5.0e9), 1, "take", "left", (0, 0, 0), 90.0),
    ]
    s = score_events(ev, [("take", 0.8, 1.5), ("place", 2.0, 3.0)])
    assert (s.true_positive, s.false_positive, s.found, s.labelled) == (1, 1, 1, 2)


def _normal_equations_by_hand(
    pts: np.ndarray, x: np.ndarray, cam: np.ndarray, max_res: float, huber: float
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Every capsule tried for every point, in plain Python (the reference)."""
    from perception.skeleton.body_fit import _CAP_A, _CAP_B, _CAP_R

    nj = len(x)
    h, g, support = np.zeros((3 * nj, 3 * nj)), np.zeros(3 * nj), np.zeros(nj)
    cost = 0.0
    for p in pts:
        best, pick = np.inf, None
        for a, b, r in zip(_CAP_A, _CAP_B, _CAP_R, strict=True):
            d_ab = x[b] - x[a]
            ll = float(d_ab @ d_ab)
            t = min(1.0, max(0.0, float((p - x[a]) @ d_ab) / ll)) if ll > 1e-12 else 0.0
            q = x[a] + t * d_ab
            e = p - q
            d = float(np.linalg.norm(e)) + 1e-9
            sgn = 1.0 if float(e @ (cam - q)) >= 0.0 else -1.0
            res = sgn * d - r
            if abs(res) < best:
                best, pick = abs(res), (a, b, t, res, sgn * e / d)
        if pick is None or best > max_res:
            continue
        a, b, t, res, n = pick
        w = 1.0 if best <= huber else huber / best
        cost += w * res * res
        support[a] += 1.0 - t
        support[b] += t
        for j, coef in ((a, -(1.0 - t)), (b, -t)):
            g[3 * j : 3 * j + 3] += w * coef * n * res
        for j, cj in ((a, -(1.0 - t)), (b, -t)):
            for k, ck in ((a, -(1.0 - t)), (b, -t)):
                h[3 * j : 3 * j + 3, 3 * k : 3 * k + 3] += cj * ck * w * np.outer(n, n)
    return cost, h, g, support


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), passes=st.integers(1, 3))
def test_the_normal_equations_skip_only_capsules_that_could_not_win(seed: int, passes: int) -> None:
    # The kernel tries each point's last capsule first and skips capsules whose
    # bounding sphere is too far: it must give what trying every capsule gives, on
    # the first pass (no last capsule) and on later ones (the pose having moved).
    from perception.skeleton.body_fit import _CAP_A, _CAP_B, _CAP_R, _normal_equations

    rng = np.random.default_rng(seed)
    x = template_pose(1.75, np.zeros(2), np.array([1.0, 0.0]))
    cam = np.array([-3.0, 0.0, 1.0])
    pts = x[rng.integers(0, len(x), 120)] + rng.normal(0.0, 0.12, (120, 3))
    nj = len(x)
    last = np.full(len(pts), -1, dtype=np.int64)
    for _ in range(passes):
        x = x + rng.normal(0.0, 0.02, x.shape)
        h, g, sup = np.zeros((3 * nj, 3 * nj)), np.zeros(3 * nj), np.zeros(nj)
        cost = _normal_equations(pts, x, _CAP_A, _CAP_B, _CAP_R, cam, 0.15, 0.03, h, g, sup, last)
        want = _normal_equations_by_hand(pts, x, cam, 0.15, 0.03)
        assert cost == pytest.approx(want[0], rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(h, want[1], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(g, want[2], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(sup, want[3], rtol=1e-9, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), prior=st.sampled_from([2.0, 1e-3]))
def test_the_block_solver_gives_what_a_dense_solve_gives(seed: int, prior: float) -> None:
    # The fit's system is nonzero only between joints that share a capsule or a bone;
    # eliminating the joints leaves first must give numpy's dense solution.
    from perception.skeleton.body_fit import _CAP_A, _CAP_B, _NBR, _ORDER, _solve_blocks

    rng = np.random.default_rng(seed)
    nj = len(MODEL_JOINTS)
    h = np.eye(3 * nj) * prior
    pairs = [(j, int(PARENT[j])) for j in range(1, nj)]
    pairs += list(zip(_CAP_A.tolist(), _CAP_B.tolist(), strict=True))
    for a, b in pairs:  # each edge adds a positive semi-definite term, as a residual does
        jac = np.zeros((3, 3 * nj))
        jac[:, 3 * a : 3 * a + 3] = rng.normal(size=(3, 3))
        jac[:, 3 * b : 3 * b + 3] = rng.normal(size=(3, 3))
        h += jac.T @ jac * rng.uniform(0.1, 50.0)
    g = rng.normal(size=3 * nj)
    want = np.linalg.solve(h, g)
    out = np.empty(3 * nj)
    _solve_blocks(h.copy(), g.copy(), _ORDER, _NBR, out)
    np.testing.assert_allclose(out, want, rtol=1e-7, atol=1e-9 * np.abs(want).max())


def test_the_block_solver_keeps_a_joint_nothing_holds_where_it_is() -> None:
    # Without a prior, a joint without points or bone lengths has a zero block: it
    # does not move (a dense solve would call the system singular).
    from perception.skeleton.body_fit import _NBR, _ORDER, _solve_blocks

    nj = len(MODEL_JOINTS)
    h = np.eye(3 * nj)
    hand = MODEL_JOINTS.index("hand_left")
    h[3 * hand : 3 * hand + 3, 3 * hand : 3 * hand + 3] = 0.0
    g = np.ones(3 * nj)
    out = np.empty(3 * nj)
    _solve_blocks(h.copy(), g.copy(), _ORDER, _NBR, out)
    assert np.all(out[3 * hand : 3 * hand + 3] == 0.0)
    others = np.ones(3 * nj, dtype=bool)
    others[3 * hand : 3 * hand + 3] = False
    np.testing.assert_allclose(out[others], 1.0)


_coords = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(st.lists(_coords, min_size=3 * len(MODEL_JOINTS), max_size=3 * len(MODEL_JOINTS)))
def test_torso_frame_is_the_cross_product_frame_written_out(flat: list[float]) -> None:
    from perception.skeleton.body_model import torso_frame

    x = np.array(flat).reshape(len(MODEL_JOINTS), 3)
    j = {n: i for i, n in enumerate(MODEL_JOINTS)}
    across = x[j["shoulder_left"]] - x[j["shoulder_right"]] + x[j["hip_left"]] - x[j["hip_right"]]
    left = np.array([across[0], across[1], 0.0])
    left /= np.linalg.norm(left) + 1e-12
    up = np.array([0.0, 0.0, 1.0])
    want = np.stack([np.cross(left, up), left, up], axis=1)
    o, r = torso_frame(x)
    np.testing.assert_allclose(r, want, atol=1e-12)
    np.testing.assert_array_equal(o, x[0])
    if np.linalg.norm(across[:2]) > 1e-6:
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-9)


def test_girdle_directions_are_built_once_and_cannot_be_changed() -> None:
    a, b = girdle_directions(BodySettings()), girdle_directions(BodySettings())
    assert a is b
    with pytest.raises(ValueError, match="read-only"):
        a[0, 0] = 1.0


_vec = st.lists(_coords, min_size=3, max_size=3)


@settings(max_examples=200, deadline=None)
@given(_vec, _vec, _vec)
def test_elbow_angles_agree_with_numpy(sh: list[float], el: list[float], wr: list[float]) -> None:
    from perception.skeleton.gestures import elbow_angles

    def angle(a: np.ndarray, b: np.ndarray) -> float:
        c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-12))
        return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))

    s, e, w, up = np.array(sh), np.array(el), np.array(wr), np.array([0.0, 0.0, 1.0])
    want = (angle(e - s, w - e), angle(e - s, -up), angle(w - e, -up))
    # arccos is steep at +-1: compare the cosines' angles loosely there.
    np.testing.assert_allclose(elbow_angles(s, e, w, up), want, atol=1e-5)
