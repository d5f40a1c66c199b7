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
from sim.controller import ControllerSettings
from sim.engine import CellSim
from sim.run import run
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
    """A person like the demo's (configs/demo.toml: the built-in standing body at
    0.9 m/s), walking from 4.2 m to 1.85 m from :data:`CAMERA` (0.35 m from the table,
    nearer than the demo's gesture station: the arm is in the picture) and coming in
    twice: standing at the far end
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
