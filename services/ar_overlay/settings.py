"""AR overlay service settings. The state and logic are the pure ``ar_overlay`` package
(:class:`ar_overlay.ArSession`, :class:`ar_overlay.OverlayRenderer`,
:class:`ar_overlay.RealPartDetector`); the node feeds them from the bus."""

from __future__ import annotations

from typing import Annotated

import msgspec

from ar_overlay import ArSettings, FixedBox, PartSpec, TargetPose
from sensors.camera import CameraMount

__all__ = ["DEFAULT_SESSION", "ArOverlaySettings"]

#: The demo cell's parts and table.
DEFAULT_SESSION = ArSettings(
    parts=(
        PartSpec(
            name="bracket",
            size_m=(0.06, 0.06, 0.04),
            colour_rgb=(255, 140, 0),
            target=TargetPose(position_m=(0.55, -0.30, 0.125)),
        ),
        PartSpec(
            name="cover",
            shape="cylinder",
            size_m=(0.07, 0.07, 0.02),
            colour_rgb=(200, 60, 255),
            target=TargetPose(position_m=(0.55, -0.30, 0.16)),
        ),
    ),
    fixed=(FixedBox(name="table", center_m=(0.45, 0.0, 0.05), size_m=(0.5, 0.9, 0.1)),),
)


class ArOverlaySettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<name>]`` of kind ``ar_overlay``.

    Attributes:
        robot: Robot description file (relative to the cell config).
        session: Parts, fixed obstacles, clearances (:class:`ar_overlay.ArSettings`).
        session_file: Where placed parts are saved and loaded ("" = not kept).
        camera: The camera the overlay is drawn on and real parts are found in (its
            table as the simulator's; ``None`` = no overlay, no real parts).
        parts_camera: The camera real parts are found in, if not ``camera`` (one that
            looks down at the table).
        table: Name of the fixed box real parts lie on.
        skeletons_stream: People (held parts follow their hands).
        joint_state_stream: The robot's joints.
        overlay_rate_hz: Overlay images per second.
        real_parts_period_s: Time between real-part detections.
        real_parts_joint_gap_s: A table frame is searched for parts with the robot's
            links left out where they were at its stamp; with no joint state within
            this of it (s), it is not searched (counted as
            ``real_parts_without_joints``).
        mjpeg_port: Serve the overlay live on ``http://127.0.0.1:<port>/`` (0 = off).
    """

    robot: str = "robots/lrmate200ib_opw.toml"
    session: ArSettings = DEFAULT_SESSION
    session_file: str = ""
    camera: CameraMount | None = None
    parts_camera: CameraMount | None = None
    table: str = "table"
    skeletons_stream: str = "human/skeletons"
    joint_state_stream: str = "robot/joint_state"
    overlay_rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=30.0)] = 10.0
    real_parts_period_s: Annotated[float, msgspec.Meta(gt=0.0)] = 1.0
    real_parts_joint_gap_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.1
    mjpeg_port: Annotated[int, msgspec.Meta(ge=0, le=65535)] = 0
