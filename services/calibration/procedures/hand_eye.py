"""Hand-eye calibration: the board and the camera, one of them carried by the robot."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from bus.errors import CalibrationError
from bus.messages import CameraInfo, JointState, Message, RawImage
from kinematics.model import ArmModel
from sensors.calibration.board import BoardSpec, Detection, detect
from sensors.calibration.frames import grey_image
from sensors.calibration.handeye import handeye, handeye_board_on_robot
from sensors.calibration.registration import board_pose
from sensors.pinhole import Intrinsics
from services.calibration.procedures.procedure import (
    KnownIntrinsics,
    Mount,
    RobotFrames,
    Solution,
    pose_text,
    reprojection_px,
)

__all__ = [
    "HandEyeProcedure",
]

Array = NDArray[np.float64]


class HandEyeProcedure(RobotFrames):
    """Hand-eye (AX = XB) from board views and the joint states at their stamps.

    Args:
        spec: The board.
        camera: Camera name.
        arm: The robot (forward kinematics to the flange).
        mount: ``camera-on-robot`` (static board) or ``board-on-robot`` (static camera).
        image: Which image stream shows the board (``rgb`` or ``ir``).
        k: The camera's intrinsics (else from its camera_info).
        max_joint_speed_rad_s: Frames while a joint moves faster are left out.
        still_window_s: ... within this time of the frame's stamp.
        max_reprojection_px: Views whose board pose fits worse are left out.
    """

    kind = "handeye"

    def __init__(
        self,
        spec: BoardSpec,
        camera: str,
        arm: ArmModel,
        mount: Mount = "board-on-robot",
        image: str = "rgb",
        k: Intrinsics | None = None,
        max_joint_speed_rad_s: float = 0.05,
        still_window_s: float = 0.1,
        max_reprojection_px: float = 2.0,
    ) -> None:
        super().__init__(camera, arm, max_joint_speed_rad_s, still_window_s)
        if mount not in ("camera-on-robot", "board-on-robot"):
            raise CalibrationError(f"mount = {mount!r}; allowed: camera-on-robot, board-on-robot")
        self.spec = spec
        self.mount = mount
        self.image = image
        info = "rgb_camera_info" if image == "rgb" else "camera_info"
        self.k = KnownIntrinsics(self.stream(info), k)
        self.max_reprojection_px = max_reprojection_px
        self.views: list[tuple[int, Detection]] = []

    def inputs(self) -> dict[str, type[Message]]:
        info = "rgb_camera_info" if self.image == "rgb" else "camera_info"
        return {
            self.stream(self.image): RawImage,
            self.stream(info): CameraInfo,
            "robot/joint_state": JointState,
        }

    def _add(self, stream: str, msg: Message) -> None:
        if isinstance(msg, JointState):
            self.track.add(msg)
        elif isinstance(msg, CameraInfo):
            self.k.update(msg)
        elif isinstance(msg, RawImage):
            name = f"{stream}@{msg.stamp_ns}"
            try:
                self.views.append((msg.stamp_ns, detect(self.spec, grey_image(msg, stream), name)))
            except CalibrationError as exc:
                if "board not found" not in exc.problem:
                    raise
                self.counts.reject("board not found")

    def samples(self) -> int:
        return len(self.views)

    def solve(self) -> Solution:
        self.require("robot/joint_state", self.stream(self.image))
        k = self.k.get()
        self.check_sizes(self.stream(self.image), k)
        base_T_flange, camera_T_board = [], []
        for stamp, view in self.views:
            q = self.joints_at(stamp)
            if q is None:
                continue
            pose = board_pose(view, k)
            if reprojection_px(view, pose, k) > self.max_reprojection_px:
                limit = self.max_reprojection_px
                self.counts.reject(f"board pose reprojects worse than {limit} px")
                continue
            base_T_flange.append(self.arm.fk(q, "flange"))
            camera_T_board.append(pose)
        if len(base_T_flange) < 3:
            raise CalibrationError(
                f"{len(base_T_flange)} still robot poses with the board seen; need at least 3 "
                f"({len(self.views)} views with the board, {len(self.track)} joint states)"
            )
        report = [f"hand-eye ({self.mount}) from {len(base_T_flange)} still poses:"]
        if self.mount == "camera-on-robot":
            r = handeye(base_T_flange, camera_T_board)
            s = r.spread_std_m * 1000
            report += [
                f"  camera at {pose_text(r.flange_T_camera)} on the flange",
                f"  board in the base frame: spread (std) x {s[0]:.2f} y {s[1]:.2f} "
                f"z {s[2]:.2f} mm",
            ]
            result = r.to_json()
        else:
            b = handeye_board_on_robot(base_T_flange, camera_T_board)
            s = b.spread_std_m * 1000
            report += [
                f"  camera at {pose_text(b.base_T_camera)} in the base frame",
                f"  board at {pose_text(b.flange_T_board)} on the flange; spread (std) "
                f"x {s[0]:.2f} y {s[1]:.2f} z {s[2]:.2f} mm",
            ]
            result = b.to_json()
        result |= {"mount": self.mount, "camera_frame": f"{self.camera}_{self.image}"}
        return Solution(self.kind, result, report + self.counts.lines("frames"))
