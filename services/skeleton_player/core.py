"""Skeleton player core: a recorded Kinect stream -> ``Skeletons`` messages in the cell frame."""

from __future__ import annotations

from typing import Annotated

import msgspec
import numpy as np

from bus.messages import GestureEvent, Person, SkeletonJoint, Skeletons
from kinematics import apply_transform, make_transform, rpy_to_matrix
from perception.skeleton.gestures import GestureSettings
from perception.skeleton.skeleton_gestures import SkeletonGestures
from sensors.kinect_recordings import SkeletonRecording

__all__ = ["SkeletonPlayerCore", "SkeletonPlayerSettings"]


class SkeletonPlayerSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<skeleton_player>]``.

    Attributes:
        file: Kinect v1 (MSRC-12) or v2 (KinectReader) recording, relative to the config.
        rate: 1 = recorded timing, 0 = as fast as possible.
        loop: Start again at the end.
        frame_id: Frame of the published joints.
        sensor_xyz_m: Sensor origin in ``frame_id``, metres.
        sensor_rpy_rad: Sensor orientation in ``frame_id`` (roll, pitch, yaw), radians.
        track_id: Track id given to the recorded person.
        gestures: The take/place detector's settings (the depth tracker's, [HRI-3D]
            section 5) for ``human/gestures`` from the played stream; ``None``: none
            are published. Up is the sensor's +y (Kinect skeleton space) turned by
            ``sensor_rpy_rad``: a level sensor.
        start_s: Play from this far into the recording, seconds.
        end_s: ... up to here (``None``: its end).
    """

    file: str
    rate: Annotated[float, msgspec.Meta(ge=0.0)] = 1.0
    loop: bool = False
    frame_id: str = "kinect"
    sensor_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sensor_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    track_id: Annotated[int, msgspec.Meta(ge=0)] = 1
    gestures: GestureSettings | None = GestureSettings()
    start_s: Annotated[float, msgspec.Meta(ge=0.0)] = 0.0
    end_s: Annotated[float, msgspec.Meta(gt=0.0)] | None = None

    def __post_init__(self) -> None:
        if self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f"end_s = {self.end_s} s is not after start_s = {self.start_s} s")


class SkeletonPlayerCore:
    """Turns frame ``i`` of a recording into a ``Skeletons`` message.

    Positions are mapped into ``frame_id`` once at construction; velocities are
    central differences over the recorded timestamps (forward/backward at the
    ends), in m/s, for joints tracked in consecutive frames.

    Args:
        recording: The loaded recording.
        settings: Frame and sensor pose.
    """

    def __init__(self, recording: SkeletonRecording, settings: SkeletonPlayerSettings) -> None:
        self.recording = recording
        self.settings = settings
        frame_T_sensor = make_transform(
            rpy_to_matrix(*settings.sensor_rpy_rad), np.asarray(settings.sensor_xyz_m)
        )
        self.positions_m = apply_transform(frame_T_sensor, recording.positions_m)
        t_s = recording.t_ns.astype(np.float64) / 1e9
        if len(t_s) >= 2:
            self.velocities_m_s = np.gradient(self.positions_m, t_s, axis=0)
        else:
            self.velocities_m_s = np.zeros_like(self.positions_m)
        # A velocity across a frame where the joint was absent is meaningless.
        present = recording.confidence > 0
        ok = present.copy()
        ok[1:] &= present[:-1]
        ok[:-1] &= present[1:]
        self.velocities_m_s[~ok] = 0.0
        up = frame_T_sensor[:3, :3] @ np.array([0.0, 1.0, 0.0])
        self.gestures = (
            SkeletonGestures(settings.gestures, up) if settings.gestures is not None else None
        )
        t0 = int(recording.t_ns[0]) if len(recording.t_ns) else 0
        rel = recording.t_ns - t0
        self.frames = [
            i
            for i in range(len(rel))
            if rel[i] >= settings.start_s * 1e9
            and (settings.end_s is None or rel[i] <= settings.end_s * 1e9)
        ]

    def __len__(self) -> int:
        return len(self.recording.t_ns)

    def offset_ns(self, i: int) -> int:
        """Time of frame ``i`` after the first frame played, ns."""
        first = self.frames[0] if self.frames else 0
        return int(self.recording.t_ns[i] - self.recording.t_ns[first])

    def gesture_events(self, msg: Skeletons) -> list[GestureEvent]:
        """The take/place events of a played frame (none when gestures are off)."""
        return self.gestures.step(msg) if self.gestures is not None else []

    def message(self, i: int, stamp_ns: int) -> Skeletons:
        """Frame ``i`` stamped ``stamp_ns``; no people if the sensor saw nobody."""
        conf = self.recording.confidence[i]
        joints = tuple(
            SkeletonJoint(
                name=name,  # type: ignore[arg-type]
                position_m=tuple(self.positions_m[i, j].tolist()),  # type: ignore[arg-type]
                velocity_m_s=tuple(self.velocities_m_s[i, j].tolist()),  # type: ignore[arg-type]
                confidence=float(conf[j]),
            )
            for j, name in enumerate(self.recording.joint_names)
            if conf[j] > 0
        )
        people = (Person(track_id=self.settings.track_id, joints=joints),) if joints else ()
        return Skeletons(
            stamp_ns=stamp_ns,
            frame_id=self.settings.frame_id,
            people=people,
            source=self.recording.name,
        )
