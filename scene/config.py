"""``[services.<name>.scene]``: what a recorder or a live viewer draws the scene with."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import msgspec

from sensors.camera import CameraMount

if TYPE_CHECKING:  # its module imports Foxglove's classes: only when a scene is made
    from scene.recording import SceneSamples

__all__ = ["FixedBoxConfig", "SceneConfig"]


class FixedBoxConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A fixed box of the scene (the table), base frame, metres."""

    name: str
    center_m: tuple[float, float, float]
    size_m: tuple[float, float, float]


class SceneConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The cell's 3D scene (``scene.core``: ``scene/transforms``, ``scene/entities``,
    ``scene/truth`` in Foxglove's schemas), made from joint states, skeletons,
    overrides and parts.

    Attributes:
        robot: Robot description (relative to the cell config).
        cameras: The cameras' mounts, for their frames (``<name>_depth``, ``_rgb``).
        boxes: Fixed boxes to draw (the table).
        transforms_hz: The arm's transforms at most this often.
    """

    robot: str
    cameras: tuple[CameraMount, ...] = ()
    boxes: tuple[FixedBoxConfig, ...] = ()
    transforms_hz: Annotated[float, msgspec.Meta(gt=0.0, le=200.0)] = 30.0

    def samples(self, resolve: Callable[[str], Path]) -> SceneSamples:
        """The scene maker this describes (``resolve``: a path of the config, made
        absolute); imports the kinematics and Foxglove's classes only now."""
        from kinematics import ArmModel, load_robot_config
        from scene.cameras import camera_frames
        from scene.core import FixedBox, SceneCore, SceneSettings
        from scene.recording import SceneSamples

        arm = ArmModel.from_config(load_robot_config(resolve(self.robot)))
        boxes = tuple(FixedBox(b.name, b.center_m, b.size_m) for b in self.boxes)
        settings = SceneSettings(self.transforms_hz, boxes=boxes)
        return SceneSamples(SceneCore(arm, camera_frames(self.cameras), settings))
