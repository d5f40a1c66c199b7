"""Hand-eye calibration (AX = XB) for a camera carried by the robot (eye-in-hand), and the
consistency check users want from it: where the static board lands in the base frame."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from bus.errors import CalibrationError
from kinematics.transforms import invert_transform, make_transform

__all__ = [
    "BoardOnRobotResult",
    "HandEyeResult",
    "handeye",
    "handeye_board_on_robot",
    "load_pose_pairs",
]

Array = NDArray[np.float64]

#: The AX = XB solvers of OpenCV's ``calibrateHandEye`` by name; ``park`` (Park & Martin
#: 1994, a closed form over all pose pairs) is the default.
METHODS = {
    "park": cv2.CALIB_HAND_EYE_PARK,
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}


def _log_rotation(r: Array) -> Array:
    """The rotation vector of R (axis times angle)."""
    vec, _ = cv2.Rodrigues(r)
    out: Array = vec.ravel()
    return out


def _check_rotation_axes(base_T_flange: list[Array], camera_T_board: list[Array]) -> None:
    """AX = XB has one solution only if the flange's motions between poses rotate about
    at least two independent axes (OpenCV's solvers do not check it)."""
    m = np.zeros((3, 3))
    n = len(base_T_flange)
    for i in range(n):
        for j in range(i + 1, n):
            a = np.linalg.inv(base_T_flange[i]) @ base_T_flange[j]
            b = camera_T_board[i] @ np.linalg.inv(camera_T_board[j])
            m += np.outer(_log_rotation(b[:3, :3]), _log_rotation(a[:3, :3]))
    w = np.linalg.eigvalsh(m.T @ m)
    if w.min() <= 1e-12 * max(w.max(), 1e-300):
        raise CalibrationError("the motions do not rotate about enough independent axes")


def _solve(base_T_flange: list[Array], camera_T_board: list[Array], method: str) -> Array:
    """``flange_T_camera`` from OpenCV's ``calibrateHandEye`` (its gripper is our flange,
    its target our board)."""
    r, t = cv2.calibrateHandEye(
        [x[:3, :3] for x in base_T_flange],
        [x[:3, 3] for x in base_T_flange],
        [x[:3, :3] for x in camera_T_board],
        [x[:3, 3] for x in camera_T_board],
        method=METHODS[method],
    )
    return make_transform(np.asarray(r, dtype=float), np.asarray(t, dtype=float).ravel())


@dataclass(frozen=True)
class HandEyeResult:
    """The camera on the flange, and how consistently it puts the board in the base frame.

    Attributes:
        flange_T_camera: 4x4, metres.
        base_T_board: Mean board pose in the base frame, 4x4.
        board_positions_m: The board's position in the base frame from each pair, (N, 3).
        spread_std_m: Standard deviation of those positions per axis (x, y, z).
        method: The AX = XB solver used.
    """

    flange_T_camera: Array
    base_T_board: Array
    board_positions_m: Array
    spread_std_m: Array
    method: str

    def to_json(self) -> dict[str, object]:
        """JSON-ready fields."""
        return {
            "flange_T_camera": self.flange_T_camera.tolist(),
            "base_T_board": self.base_T_board.tolist(),
            "board_spread_std_m": self.spread_std_m.tolist(),
            "pairs": len(self.board_positions_m),
            "method": self.method,
        }


def load_pose_pairs(
    folder: Path, robot_units: str = "mm"
) -> tuple[list[Array], list[Array], list[str]]:
    """Read ``pose_NNN.txt`` (4x4 base->flange, translation in ``robot_units``) and
    ``boardpose_NNN.npz`` (rvec, tvec of the board in the camera, metres) pairs.

    Raises:
        CalibrationError: No pairs, a malformed file (``file: problem``), unknown units.
    """
    scale = {"mm": 1e-3, "m": 1.0}.get(robot_units)
    if scale is None:
        raise CalibrationError(f"robot_units = {robot_units!r}; allowed: mm, m")
    base_T_flange, camera_T_board, names = [], [], []
    for pose_file in sorted(folder.glob("pose_*.txt")):
        idx = re.sub(r"^pose_", "", pose_file.stem)
        board_file = folder / f"boardpose_{idx}.npz"
        if not board_file.exists():
            continue
        try:
            t = np.loadtxt(pose_file)
        except ValueError as exc:
            raise CalibrationError(f"{pose_file}: not a 4x4 matrix of numbers ({exc})") from None
        if t.shape != (4, 4):
            raise CalibrationError(f"{pose_file}: shape {t.shape}, expected 4x4")
        t[:3, 3] *= scale
        with np.load(board_file) as z:
            if "rvec" not in z or "tvec" not in z:
                raise CalibrationError(f"{board_file}: needs arrays rvec and tvec")
            rot, _ = cv2.Rodrigues(np.asarray(z["rvec"], dtype=float))
            tb = make_transform(rot, np.asarray(z["tvec"], dtype=float).ravel())
        base_T_flange.append(t)
        camera_T_board.append(tb)
        names.append(idx)
    if not names:
        raise CalibrationError(f"{folder}: no pose_NNN.txt / boardpose_NNN.npz pairs")
    return base_T_flange, camera_T_board, names


def handeye(
    base_T_flange: list[Array], camera_T_board: list[Array], method: str = "park"
) -> HandEyeResult:
    """Solve AX = XB for the camera's pose on the flange (OpenCV's ``calibrateHandEye``).

    Args:
        base_T_flange: The flange in the robot base frame at each pose, 4x4, metres.
        camera_T_board: The board in the camera frame at the same poses, 4x4, metres.
        method: A solver of :data:`METHODS`.

    Raises:
        CalibrationError: An unknown method, fewer than 3 pairs, or motions without
            enough rotation.
    """
    if method not in METHODS:
        raise CalibrationError(f"method = {method!r}; allowed: {', '.join(METHODS)}")
    n = len(base_T_flange)
    if n < 3 or n != len(camera_T_board):
        raise CalibrationError(
            f"{n} robot poses and {len(camera_T_board)} board poses; need >= 3 pairs"
        )
    rots = [t[:3, :3] for t in base_T_flange]
    spread = max(
        float(np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1) / 2, -1, 1))))
        for a in rots
        for b in rots
    )
    if spread < 2.0:
        raise CalibrationError(
            f"the flange rotated by at most {spread:.2f} deg between poses; "
            "AX = XB needs rotations "
            "about at least two different axes"
        )
    _check_rotation_axes(base_T_flange, camera_T_board)
    flange_T_camera = _solve(base_T_flange, camera_T_board, method)
    boards = [a @ flange_T_camera @ b for a, b in zip(base_T_flange, camera_T_board, strict=True)]
    positions = np.array([b[:3, 3] for b in boards])
    mean = boards[0].copy()
    mean[:3, 3] = positions.mean(axis=0)
    return HandEyeResult(flange_T_camera, mean, positions, positions.std(axis=0), method)


@dataclass(frozen=True)
class BoardOnRobotResult:
    """A static camera and a board carried by the robot (eye-to-hand).

    Attributes:
        base_T_camera: The camera in the robot base frame, 4x4, metres.
        flange_T_board: The board on the flange, 4x4 (mean over poses).
        board_positions_m: The board's position in the flange frame from each pair, (N, 3).
        spread_std_m: Their standard deviation per axis: how consistently the poses agree.
        method: The AX = XB solver used.
    """

    base_T_camera: Array
    flange_T_board: Array
    board_positions_m: Array
    spread_std_m: Array
    method: str

    def to_json(self) -> dict[str, object]:
        """JSON-ready fields."""
        return {
            "base_T_camera": self.base_T_camera.tolist(),
            "flange_T_board": self.flange_T_board.tolist(),
            "board_spread_std_m": self.spread_std_m.tolist(),
            "pairs": len(self.board_positions_m),
            "method": self.method,
        }


def handeye_board_on_robot(
    base_T_flange: list[Array], camera_T_board: list[Array], method: str = "park"
) -> BoardOnRobotResult:
    """Solve AX = XB for a static camera watching a board on the flange.

    ``flange_T_base_i base_T_camera camera_T_board_i = flange_T_board`` for every
    pose: the eye-in-hand problem with the robot poses inverted, so the same
    solver gives ``base_T_camera``, and the board's spread is in the flange frame.

    Raises:
        CalibrationError: Fewer than 3 pairs, or motions without enough rotation.
    """
    inv = [invert_transform(t) for t in base_T_flange]
    r = handeye(inv, camera_T_board, method)
    return BoardOnRobotResult(
        r.flange_T_camera, r.base_T_board, r.board_positions_m, r.spread_std_m, r.method
    )
