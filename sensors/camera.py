"""Where an RGB-D camera sits and what its lenses are: all a tracker, calibration or the
AR overlay needs to know of a camera (the simulator's cameras add how they are drawn)."""

from __future__ import annotations

from typing import Annotated

import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.configfile import StrictConfig
from kinematics.robot_config import Placement
from sensors.kinect import KINECT_V1_DEPTH, KINECT_V1_RGB, kinect_rgb_T_depth
from sensors.pinhole import Intrinsics

__all__ = ["CameraMount"]

Array = NDArray[np.float64]


class CameraMount(StrictConfig, frozen=True, kw_only=True):
    """One RGB-D camera: its name, pose in the robot base frame and intrinsics.

    Attributes:
        name: Camera name (``camera/<name>/...`` keys).
        look_from_m: Depth camera position in the robot base frame (m).
        look_at_m: The point it looks at (the optical frame has z forward, x right,
            y down, with the image's up towards +z of the base).
        pose: Instead of look_from/look_at: ``base_T_depth`` spelled out.
        depth: Depth camera intrinsics.
        rgb: RGB camera intrinsics.
        rgb_T_depth: Depth camera pose in the RGB camera frame (default: [HRI-3D] eq. 5).
        fps: Frame rate (Hz): a tracker judges a late or repeated frame by it.
    """

    name: str
    look_from_m: tuple[float, float, float] = (-0.8, 1.0, 1.8)
    look_at_m: tuple[float, float, float] = (1.5, 0.0, 0.7)
    pose: Placement | None = None
    depth: Intrinsics = KINECT_V1_DEPTH
    rgb: Intrinsics = KINECT_V1_RGB
    rgb_T_depth: Placement | None = None
    fps: Annotated[float, msgspec.Meta(gt=0.0, le=120.0)] = 30.0

    def base_T_depth(self) -> Array:
        """The depth camera's pose in the robot base frame."""
        if self.pose is not None:
            return self.pose.matrix()
        eye, at = np.asarray(self.look_from_m), np.asarray(self.look_at_m)
        f = at - eye
        f /= np.linalg.norm(f)
        x = np.cross(f, [0.0, 0.0, 1.0])
        if np.linalg.norm(x) < 1e-6:
            raise ValueError(f"camera {self.name} looks straight up or down; give a pose instead")
        x /= np.linalg.norm(x)
        y = np.cross(f, x)
        t = np.eye(4)
        t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, y, f, eye
        return t

    def rgb_from_depth(self) -> Placement:
        """``rgb_T_depth``, defaulting to [HRI-3D] eq. 5 (projected onto a rotation)."""
        return self.rgb_T_depth or kinect_rgb_T_depth()
