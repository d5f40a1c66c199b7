"""Skeleton player core: a recorded Kinect stream -> ``Skeletons`` messages in the cell frame."""

from __future__ import annotations

from typing import Annotated

import msgspec
import numpy as np

from bus.messages import Person, SkeletonJoint, Skeletons
from kinematics import apply_transform, make_transform, rpy_to_matrix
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
    """

    file: str
    rate: Annotated[float, msgspec.Meta(ge=0.0)] = 1.0
    loop: bool = False
    frame_id: str = "kinect"
    sensor_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sensor_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    track_id: Annotated[int, msgspec.Meta(ge=0)] = 1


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

    def __len__(self) -> int:
        return len(self.recording.t_ns)

    def offset_ns(self, i: int) -> int:
        """Time of frame ``i`` after the first frame, ns."""
        return int(self.recording.t_ns[i])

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
