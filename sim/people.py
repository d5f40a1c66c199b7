"""People in the simulated cell: a capsule body built from skeleton joints, posed from
recorded Kinect streams (or a built-in standing pose) and moved along scripted walks."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from kinematics.body import standing_pose
from kinematics.transforms import apply_transform, rpy_to_matrix
from sensors.kinect import CELL_T_SKELETON_SENSOR
from sensors.kinect_recordings import SkeletonRecording
from sim.arm_gestures import ScriptedGesture, pose_arm

__all__ = ["PersonPlayer", "Walk"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Walk:
    """A scripted walk: out along a straight line and back, with pauses.

    At each end the person turns round on the spot over the last ``turn_s`` of the
    pause (all of it if the pause is shorter), the heading easing in and out (a real
    person takes about a second); ``turn_s = 0`` turns in one step as the walk back
    starts.

    Attributes:
        start_xy_m: Where the walk starts (cell frame).
        end_xy_m: The turning point.
        speed_m_s: Walking speed.
        pause_s: Standing time at the turning point and before walking back out.
        start_s: Time the walk starts (before it, the person waits at the start).
        turn_s: Time to turn round at each end.
    """

    start_xy_m: tuple[float, float]
    end_xy_m: tuple[float, float]
    speed_m_s: float = 1.0
    pause_s: float = 3.0
    start_s: float = 0.0
    turn_s: float = 1.0

    def _turned(self, into_pause_s: float) -> float:
        """How far round (0..1) a person is, ``into_pause_s`` into a pause."""
        turn = min(self.turn_s, self.pause_s)
        if turn <= 0.0:
            return 0.0
        f = min(max((into_pause_s - (self.pause_s - turn)) / turn, 0.0), 1.0)
        return float(0.5 - 0.5 * np.cos(np.pi * f))

    def position(self, t_s: float) -> tuple[Array, float]:
        """Floor position (x, y) and heading (rad) at time ``t_s``."""
        a, b = np.asarray(self.start_xy_m), np.asarray(self.end_xy_m)
        length = float(np.linalg.norm(b - a))
        leg = length / self.speed_m_s
        heading = float(np.arctan2(*(b - a)[::-1]))
        t = t_s - self.start_s
        period = 2 * leg + 2 * self.pause_s
        t = t % period if t > 0 else 0.0
        if t < leg:
            return a + (b - a) * (t / leg), heading
        if t < leg + self.pause_s:
            return b.copy(), heading + np.pi * self._turned(t - leg)
        if t < 2 * leg + self.pause_s:
            f = (t - leg - self.pause_s) / leg
            return b + (a - b) * f, heading + np.pi
        return a.copy(), heading + np.pi + np.pi * self._turned(t - 2 * leg - self.pause_s)


class PersonPlayer:
    """One person: a pose source (recording or standing) placed by a walk.

    The recorded pose is taken relative to the person's own spine base each frame,
    lifted so the feet touch the floor, turned to the walk's heading and moved to
    its position, so any recording can walk any path.

    Args:
        walk: Where the person goes.
        recording: A recorded skeleton stream to borrow the body motion from
            (looped), or None for the built-in standing pose.
        height_scale: Scales the body (1 = as recorded).
    """

    def __init__(
        self, walk: Walk, recording: SkeletonRecording | None = None, height_scale: float = 1.0
    ) -> None:
        self.walk = walk
        self.recording = recording
        self.scale = height_scale
        self._standing = standing_pose()
        if recording is not None:
            present = recording.person_present()
            self._frames = np.nonzero(present)[0]
            cell = apply_transform(CELL_T_SKELETON_SENSOR, recording.positions_m)
            names = recording.joint_names
            self._cell = cell
            self._names = names
            feet = [names.index(n) for n in ("foot_left", "foot_right") if n in names]
            self._floor = float(np.median(cell[self._frames][:, feet, 2]))

    def joints(self, t_s: float) -> dict[str, Array]:
        """Joint positions in the cell frame at time ``t_s``."""
        pos, heading = self.walk.position(t_s)
        rot = rpy_to_matrix(0.0, 0.0, heading)
        if self.recording is None:
            local = self._standing
        else:
            rec = self.recording
            span = rec.t_ns[self._frames[-1]] - rec.t_ns[self._frames[0]]
            t_ns = rec.t_ns[self._frames[0]] + int(t_s * 1e9) % max(int(span), 1)
            i = self._frames[np.searchsorted(rec.t_ns[self._frames], t_ns, side="right") - 1]
            frame = self._cell[i]
            base = frame[self._names.index("spine_base")]
            local = {}
            for j, name in enumerate(self._names):
                if rec.confidence[i, j] > 0:
                    p = frame[j] - np.array([base[0], base[1], self._floor])
                    # The recorded person faces the sensor (-x in the cell frame): turn to +x.
                    local[name] = np.array([-p[0], -p[1], p[2]])
        return {
            n: rot @ (p * self.scale) + np.array([pos[0], pos[1], 0.0]) for n, p in local.items()
        }

    def posed(
        self, t_s: float, track_id: int, gestures: Sequence[ScriptedGesture]
    ) -> dict[str, Array]:
        """:meth:`joints` at ``t_s`` with the arm gestures scripted for ``track_id`` at
        that time blended in."""
        joints = self.joints(t_s)
        for g in gestures:
            if g.track_id == track_id and g.weight(t_s) > 0:
                heading = self.walk.position(t_s)[1]
                joints = pose_arm(joints, g, g.weight(t_s), heading)
        return joints
