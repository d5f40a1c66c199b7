"""Run the skeleton tracker against the simulator's ground truth (tests and ``bench``).

The scenario: a realistic Kinect v1-class depth camera behind the robot (noise,
quantisation, dropouts, flying pixels), the robot running its pick-and-place
cycle between the camera and the people, and people whose body motion is played
from real recorded Kinect skeleton streams, walking slowly within 1.5-3.5 m of
the camera. The background is the empty cell captured before the people come in
(as an installation would capture it); the tracker learns nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.messages import JointState, RawImage, Skeletons
from kinematics.arm_geometry import ArmGeometry
from perception.skeleton.core import OUTPUT_JOINTS, SkeletonCore, SkeletonFrame, TrackerSettings
from perception.skeleton.gestures import (
    GestureDetector,
    GestureEventData,
    GestureSettings,
    elbow_angles,
)
from sensors.kinect_recordings import load_skeleton_recording
from sensors.pinhole import Intrinsics
from sim.controller import ControllerSettings
from sim.engine import CellSim, run
from sim.scene import CameraSpec, PersonSpec, SimSettings

__all__ = [
    "HANDS",
    "SimAccuracy",
    "TwoVisits",
    "depth_of",
    "empty_background",
    "run_on_sim",
    "sim_people",
    "sim_two_visits",
]

Array = NDArray[np.float64]
HANDS = ("hand_left", "hand_right")
CAMERA = CameraSpec(
    name="cam0",
    look_from_m=(-0.8, 0.0, 1.6),
    look_at_m=(2.0, 0.0, 0.9),
    effects="realistic",
    render_rgb=False,
)


def sim_people(data: Path, n: int = 1, seconds: float = 10.0) -> tuple[PersonSpec, ...]:
    """``n`` people (MSRC-12 recordings), walking slowly 1.5-3.5 m from :data:`CAMERA`."""
    recs = sorted((data / "msrc12_kinectv1").glob("*.csv"))
    lanes = ((0.0,), (-0.8, 0.8), (-1.0, 0.0, 1.0))[n - 1]
    out = []
    for i, y in enumerate(lanes):
        x_far, x_near = 2.6 - 0.3 * i, 0.9 + 0.2 * i
        out.append(
            PersonSpec(
                recording=str(recs[i % len(recs)]),
                start_xy_m=(x_far, y),
                end_xy_m=(x_near, y * 0.8),
                speed_m_s=0.3,
                pause_s=2.0,
                track_id=i + 1,
            )
        )
    return tuple(out)


@dataclass(frozen=True)
class TwoVisits:
    """One person who comes in twice (:func:`sim_two_visits`): the walk, how long it
    takes, and when the first visit ends (the middle of the pause at the far end)."""

    people: tuple[PersonSpec, ...]
    seconds: float
    split_s: float


def sim_two_visits(pause_s: float = 2.0, wait_s: float = 1.0) -> TwoVisits:
    """The demo's person (configs/demo.toml: the built-in standing body, 4.2 m to
    1.85 m from :data:`CAMERA` at 0.9 m/s) coming in twice: standing at the far end
    for ``wait_s`` (a background learned from the first frames takes them in, and the
    wall behind them is beyond the camera's range, so it keeps them), in, back out to
    where they stood (where that model hides them: the track is dropped), and in
    again; ``pause_s`` at each end, turning round over the last second of it."""
    person = PersonSpec(
        recording="",
        start_xy_m=(3.4, 0.1),
        end_xy_m=(1.05, 0.1),
        speed_m_s=0.9,
        pause_s=pause_s,
        start_s=wait_s,
        track_id=1,
    )
    leg = float(np.linalg.norm(np.subtract(person.end_xy_m, person.start_xy_m))) / 0.9
    return TwoVisits((person,), wait_s + 3 * (leg + pause_s), wait_s + 2 * leg + 1.5 * pause_s)


def _settings(
    people: tuple[PersonSpec, ...], seed: int, camera: CameraSpec = CAMERA
) -> SimSettings:
    return SimSettings(
        seed=seed,
        controller=ControllerSettings(require_override=False),
        cameras=(camera,),
        people=people,
    )


def depth_of(msg: RawImage) -> Array:
    """A 16UC1 depth message in metres."""
    d: Array = np.frombuffer(msg.data, "<u2").reshape(msg.height, msg.width) / 1000.0
    return d


def empty_background(config_dir: Path, frames: int = 10, seed: int = 0) -> Array:
    """The empty cell (robot at home) as the camera sees it: the median of ``frames``."""
    sim = CellSim(_settings((), seed), config_dir)
    depths = [
        depth_of(o.msg)
        for o in run(sim, frames / CAMERA.fps) or []
        if o.stream == "camera/cam0/depth" and isinstance(o.msg, RawImage)
    ]
    stack = np.where(np.array(depths) > 0, np.array(depths), np.nan)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(stack, axis=0)
    out: Array = np.nan_to_num(np.asarray(med, dtype=float), nan=0.0)
    return out


@dataclass
class SimAccuracy:
    """Per-joint errors (m) of matched people at 1.5-3.5 m, and the frames themselves."""

    errors: dict[str, list[float]] = field(default_factory=dict)
    frames: int = 0
    matched: int = 0
    expected: int = 0
    results: list[SkeletonFrame] = field(default_factory=list)
    #: Each matched person's errors (m per joint) by the frame's stamp (ns).
    samples: list[tuple[int, dict[str, float]]] = field(default_factory=list)

    def per_joint(self) -> dict[str, float]:
        """Mean error per joint."""
        return {n: float(np.mean(v)) for n, v in self.errors.items() if v}

    def mpjpe(
        self,
        joints: tuple[str, ...] | None = None,
        from_s: float = -np.inf,
        to_s: float = np.inf,
    ) -> float:
        """Mean per-joint position error over ``joints`` (default: all compared), of the
        frames stamped from ``from_s`` up to ``to_s`` (default: all)."""
        if from_s == -np.inf and to_s == np.inf:
            vals = [e for n, v in self.errors.items() if joints is None or n in joints for e in v]
        else:
            vals = [
                e
                for t, errs in self.samples
                if from_s * 1e9 <= t < to_s * 1e9
                for n, e in errs.items()
                if joints is None or n in joints
            ]
        return float(np.mean(vals)) if vals else float("nan")

    def count(self, from_s: float = -np.inf, to_s: float = np.inf) -> int:
        """Matched people in the frames stamped from ``from_s`` up to ``to_s``."""
        return sum(from_s * 1e9 <= t < to_s * 1e9 for t, _ in self.samples)

    @classmethod
    def pooled(cls, *runs: SimAccuracy) -> SimAccuracy:
        """The errors and counts of several runs as one (their frames are not kept;
        the stamps of their samples are each run's own)."""
        out = cls()
        for r in runs:
            for n, v in r.errors.items():
                out.errors.setdefault(n, []).extend(v)
            out.frames += r.frames
            out.matched += r.matched
            out.expected += r.expected
            out.samples += r.samples
        return out


def run_on_sim(
    config_dir: Path,
    people: tuple[PersonSpec, ...],
    seconds: float,
    settings: TrackerSettings | None = None,
    seed: int = 0,
    warmup_s: float = 1.0,
    keep_frames: bool = False,
    drop_fraction: float = 0.0,
    learn_background: bool = False,
    fps: float | None = None,
) -> SimAccuracy:
    """Track ``people`` for ``seconds`` of simulated time and score against the truth
    (``drop_fraction``: skip that fraction of the frames at random, seeded by ``seed``,
    as a tracker that falls behind under load does; ``learn_background``: learn it from
    the first frames, people in view, instead of loading the empty cell; ``fps``: the
    camera's frame rate, if not :data:`CAMERA`'s)."""
    camera = CAMERA if fps is None else msgspec.structs.replace(CAMERA, fps=fps)
    sim = CellSim(_settings(people, seed, camera), config_dir)
    core = SkeletonCore(CAMERA.depth, CAMERA.base_T_depth(), settings, ArmGeometry(sim.arm.config))
    if not learn_background:
        core.background.load(empty_background(config_dir, seed=seed))
    truth: dict[int, Skeletons] = {}
    tracked: list[SkeletonFrame] = []
    acc = SimAccuracy()
    cam = CAMERA.base_T_depth()[:3, 3]
    drops = np.random.default_rng(seed)
    for o in run(sim, seconds) or []:
        if o.stream == "robot/joint_state" and isinstance(o.msg, JointState):
            core.joint_state(o.msg.stamp_ns, np.asarray(o.msg.position_rad))
        elif o.stream == "sim/truth/skeletons" and isinstance(o.msg, Skeletons):
            truth[o.msg.stamp_ns] = o.msg
        elif o.stream == "camera/cam0/depth" and isinstance(o.msg, RawImage):
            if drop_fraction and drops.random() < drop_fraction:
                continue
            frame = core.step(o.msg.stamp_ns, depth_of(o.msg))
            acc.frames += 1
            tracked.append(frame)
    # The truth of a frame is published just after it: score at the end.
    for frame in tracked:
        gt = truth.get(frame.stamp_ns)
        if gt is not None and frame.stamp_ns >= warmup_s * 1e9:
            _score(acc, frame, gt, cam)
    if keep_frames:
        acc.results = tracked
    return acc


def _score(acc: SimAccuracy, frame: SkeletonFrame, gt: Skeletons, cam: Array) -> None:
    for person in gt.people:
        joints = {j.name: np.asarray(j.position_m) for j in person.joints}
        if "spine_base" not in joints:
            continue
        dist = float(np.linalg.norm(joints["spine_base"][:2] - cam[:2]))
        if not 1.5 <= dist <= 3.5:
            continue
        acc.expected += 1
        best = min(
            frame.people,
            key=lambda p: float(np.linalg.norm(p.joint("spine_base") - joints["spine_base"])),
            default=None,
        )
        if best is None or np.linalg.norm(best.joint("spine_base") - joints["spine_base"]) > 0.4:
            continue
        acc.matched += 1
        errs: dict[str, float] = {}
        for i, name in enumerate(OUTPUT_JOINTS):
            if name in joints:
                err = float(np.linalg.norm(best.positions_m[i] - joints[name]))
                acc.errors.setdefault(name, []).append(err)
                errs[name] = err
        acc.samples.append((frame.stamp_ns, errs))


# --- gestures ---------------------------------------------------------------------
@dataclass
class GestureScore:
    """Events against labelled intervals."""

    true_positive: int = 0
    false_positive: int = 0
    labelled: int = 0
    found: int = 0
    events: list[GestureEventData] = field(default_factory=list)

    @property
    def precision(self) -> float:
        n = self.true_positive + self.false_positive
        return self.true_positive / n if n else 1.0

    @property
    def recall(self) -> float:
        return self.found / self.labelled if self.labelled else 1.0

    def add(self, other: GestureScore) -> None:
        self.true_positive += other.true_positive
        self.false_positive += other.false_positive
        self.labelled += other.labelled
        self.found += other.found
        self.events += other.events


def score_events(
    events: list[GestureEventData], labels: list[tuple[str, float, float]], slack_s: float = 0.5
) -> GestureScore:
    """An event is right if a label of its gesture covers its time (with ``slack_s``);
    a label is found if at least one right event falls in it."""
    sc = GestureScore(labelled=len(labels), events=list(events))
    hit = [False] * len(labels)
    for e in events:
        t = e.stamp_ns / 1e9
        ok = False
        for i, (g, a, b) in enumerate(labels):
            if g == e.gesture and a - slack_s <= t <= b + slack_s:
                ok, hit[i] = True, True
        sc.true_positive += ok
        sc.false_positive += not ok
    sc.found = sum(hit)
    return sc


def _arm_pose(pose: dict[str, Array], side: str, bend_deg: float, elev_deg: float) -> None:
    """Set one arm: upper arm raised ``elev_deg`` forward from hanging, elbow bent
    ``bend_deg`` further up (the standing pose faces +x, z up)."""
    s = pose[f"shoulder_{side}"]
    up_len = float(np.linalg.norm(pose[f"elbow_{side}"] - s))
    fore_len = float(np.linalg.norm(pose[f"wrist_{side}"] - pose[f"elbow_{side}"]))
    hand_len = float(np.linalg.norm(pose[f"hand_{side}"] - pose[f"wrist_{side}"]))

    def direction(deg: float) -> Array:
        r = np.radians(deg)
        return np.array([np.sin(r), 0.0, -np.cos(r)])

    e = s + up_len * direction(elev_deg)
    fd = direction(elev_deg + bend_deg)
    pose[f"elbow_{side}"] = e
    pose[f"wrist_{side}"] = e + fore_len * fd
    pose[f"hand_{side}"] = e + (fore_len + hand_len) * fd


def scripted_gestures(
    seed: int = 0,
) -> tuple[list[tuple[float, dict[str, Array]]], list[tuple[str, float, float]]]:
    """A scripted sequence at 30 Hz: standing, walking (arms swinging), take poses
    (elbow at 90 deg) and place poses (arm stretched out forward), with joint noise;
    returns the frames and the labelled intervals."""
    from kinematics.body import standing_pose

    rng = np.random.default_rng(seed)
    frames: list[tuple[float, dict[str, Array]]] = []
    labels: list[tuple[str, float, float]] = []
    t = 0.0
    script = ["stand", "walk", "take", "stand", "place", "walk", "take", "walk", "place"] * 2
    for k, seg in enumerate(script):
        dur = 2.0 if seg == "walk" else 1.2
        side = ("right", "left")[k % 2]
        start = t
        while t < start + dur:
            pose = standing_pose()
            ph = 2 * np.pi * 0.9 * t
            if seg == "walk":
                pose = {n: p + np.array([0.8 * t, 0.0, 0.0]) for n, p in pose.items()}
                _arm_pose(pose, "left", 20 + 10 * np.sin(ph), 25 * np.sin(ph))
                _arm_pose(pose, "right", 20 - 10 * np.sin(ph), -25 * np.sin(ph))
            elif seg == "take":
                _arm_pose(pose, side, 90 + 8 * np.sin(ph), 10 + 10 * np.sin(ph))
            elif seg == "place":
                _arm_pose(pose, side, 5 + 5 * np.sin(ph), 80 + 10 * np.sin(ph))
            noisy = {n: p + rng.normal(0, 0.015, 3) for n, p in pose.items()}
            frames.append((t, noisy))
            t += 1 / 30
        if seg in ("take", "place"):
            labels.append((seg, start, t))
    return frames, labels


def gestures_on_scripted(settings: GestureSettings | None = None, seed: int = 0) -> GestureScore:
    """Precision/recall of the detector on :func:`scripted_gestures`."""
    frames, labels = scripted_gestures(seed)
    det = GestureDetector(settings or GestureSettings())
    events = [e for t, j in frames for e in det.step(int(t * 1e9), 1, j)]
    return score_events(events, labels)


def gestures_on_recording(
    path: Path,
    settings: GestureSettings | None = None,
    stretched_max_bend_deg: float | None = 35.0,
) -> GestureScore:
    """The detector on an MSRC-12 G1 stream ("lift outstretched arms", Start system).

    The MSRC-12 label files (.tagstream) are not in ../shared/data, so the labels are
    made here from the recorded joints: a *lift* is both hands above the head for 0.3 s
    or more. A lift is a labelled *place* (the seed's stretched arm) when the median
    elbow bend of both arms over it is at most ``stretched_max_bend_deg``; a lift with
    the elbows bent more (subject p21: 38-80 deg) is neither gesture, so any event in
    it is wrong. ``None``: every lift is a *place* whatever the arms do. *Take* is
    never labelled. Kinect skeleton space: +y is up.
    """
    rec = load_skeleton_recording(path)
    names = rec.joint_names
    present = rec.person_present()
    pos = rec.positions_m
    head, hl, hr = (names.index(n) for n in ("head", "hand_left", "hand_right"))
    above = present & (pos[:, hl, 1] > pos[:, head, 1]) & (pos[:, hr, 1] > pos[:, head, 1])
    up = np.array([0.0, 1.0, 0.0])

    def bend(f: int, side: str) -> float:
        sh, el, wr = (pos[f, names.index(f"{n}_{side}")] for n in ("shoulder", "elbow", "wrist"))
        return elbow_angles(sh, el, wr, up)[0]

    t = rec.t_ns / 1e9
    labels: list[tuple[str, float, float]] = []
    i = 0
    while i < len(above):
        if above[i]:
            j = i
            while j + 1 < len(above) and above[j + 1]:
                j += 1
            if t[j] - t[i] >= 0.3:
                worst = max(
                    float(np.median([bend(f, side) for f in range(i, j + 1)]))
                    for side in ("left", "right")
                )
                if stretched_max_bend_deg is None or worst <= stretched_max_bend_deg:
                    labels.append(("place", float(t[i]), float(t[j])))
            i = j + 1
        else:
            i += 1
    det = GestureDetector(settings or GestureSettings(), up=up)
    events = []
    for f in np.nonzero(present)[0]:
        joints = {n: pos[f, k] for k, n in enumerate(names) if rec.confidence[f, k] > 0}
        events += det.step(int(rec.t_ns[f]), 1, joints)
    return score_events(events, labels)


# --- real depth -------------------------------------------------------------------
#: URFD fall-01 frames in which the person only walks (the fall starts near frame 70:
#: the head drops from there on).
WALKING_FRAMES = 60
URFD_K = Intrinsics(width=640, height=480, fx=580.0, fy=580.0, cx=320.0, cy=240.0)


def load_urfd(folder: Path) -> list[Array]:
    """The URFD fall-01 camera-0 depth frames, metres (``depth_mm = 6000 P / 65535``)."""
    import cv2

    paths = sorted((folder / "depth").glob("fall-01-cam0-d-*.png"))
    return [cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(float) * 6.0 / 65535 for p in paths]


def floor_frame(depth_m: Array, k: Intrinsics) -> Array:
    """``base_T_depth`` of a camera from the floor in ``depth_m`` (RANSAC plane, open3d):
    z up from the floor, x along the view on the floor, origin under the camera."""
    import open3d as o3d

    v, u = np.mgrid[0 : k.height : 2, 0 : k.width : 2]
    z = depth_m[::2, ::2]
    sel = (z > 0) & (v > k.height * 0.55)
    pts = np.stack([(u[sel] - k.cx) * z[sel] / k.fx, (v[sel] - k.cy) * z[sel] / k.fy, z[sel]], 1)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    o3d.utility.random.seed(0)  # RANSAC: the same floor (and figures) every run
    plane, _ = pcd.segment_plane(0.03, 3, 200)
    a, b, c, d = plane
    n = np.array([a, b, c])
    if n[1] > 0:  # the normal must point up, i.e. against the camera's y (down)
        n, d = -n, -d
    scale = np.linalg.norm(n)
    n, d = n / scale, d / scale
    height = d  # camera (origin) to the plane: n . 0 + d
    fwd = np.array([0.0, 0.0, 1.0]) - n * n[2]
    fwd /= np.linalg.norm(fwd)
    left = np.cross(n, fwd)
    depth_T_base = np.eye(4)
    rot = np.stack([fwd, left, n], axis=1)  # base axes in the camera frame
    depth_T_base[:3, :3] = rot
    depth_T_base[:3, 3] = -n * height
    base_T_depth: Array = np.linalg.inv(depth_T_base).astype(float)
    return base_T_depth


@dataclass
class RealDepthResult:
    """The tracker on real depth frames."""

    frames: int
    detected: int
    plausible: int
    bone_cv: dict[str, float]
    camera_height_m: float
    ms_per_frame: float
    events: int = 0
    events_walking: int = 0


def run_on_real(folder: Path, settings: TrackerSettings | None = None) -> RealDepthResult:
    """Track the person walking in URFD fall-01 (no robot). The background is the
    per-pixel median of the whole sequence (a loaded empty-room model: the person
    covers any pixel only a short part of the time); the floor gives the frame."""
    import time

    frames = load_urfd(folder)
    stack = np.where(np.array(frames) > 0, np.array(frames), np.nan)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        bg = np.nan_to_num(np.nanmedian(stack, axis=0), nan=0.0)
    base_T_depth = floor_frame(bg, URFD_K)
    core = SkeletonCore(URFD_K, base_T_depth, settings)
    core.background.load(bg)
    detected = plausible = events = walking = 0
    bones: dict[str, list[float]] = {}
    pairs = (
        ("spine_shoulder", "head"),
        ("spine_base", "spine_shoulder"),
        ("shoulder_left", "elbow_left"),
        ("shoulder_right", "elbow_right"),
        ("hip_left", "knee_left"),
        ("hip_right", "knee_right"),
        ("knee_left", "ankle_left"),
        ("knee_right", "ankle_right"),
    )
    t0 = time.perf_counter()
    for i, d in enumerate(frames):
        fr = core.step(33_333_333 * (i + 1), d)
        events += len(fr.events)
        walking += len(fr.events) if i < WALKING_FRAMES else 0
        if not fr.people:
            continue
        detected += 1
        p = max(fr.people, key=lambda q: float(q.confidence.mean()))
        if p.joint("head")[2] > p.joint("neck")[2] > p.joint("spine_mid")[2]:
            plausible += 1
        for a, b in pairs:
            bones.setdefault(f"{a}-{b}", []).append(float(np.linalg.norm(p.joint(a) - p.joint(b))))
    ms = (time.perf_counter() - t0) / len(frames) * 1e3
    cv = {k: float(np.std(v) / np.mean(v)) for k, v in bones.items()}
    return RealDepthResult(
        len(frames), detected, plausible, cv, float(base_T_depth[2, 3]), ms, events, walking
    )
