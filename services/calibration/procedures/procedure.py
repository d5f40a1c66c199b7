"""What every calibration procedure shares: the messages-in, calibration-out interface
(:class:`Procedure`), its :class:`Solution`, the counted rejections, the camera's
intrinsics as they arrive, and the joint states of the robot-borne procedures."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from bus.errors import CalibrationError
from bus.messages import CameraInfo, Message, RawImage
from kinematics.model import ArmModel
from sensors.calibration.board import Detection
from sensors.calibration.frames import JointTrack, intrinsics_of
from sensors.pinhole import Intrinsics

__all__ = [
    "Counts",
    "KnownIntrinsics",
    "Mount",
    "Procedure",
    "RobotFrames",
    "Solution",
    "check_size",
    "pose_text",
    "reprojection_px",
]

Array = NDArray[np.float64]
Mount = Literal["camera-on-robot", "board-on-robot"]


@dataclass(frozen=True)
class Solution:
    """A solved calibration.

    Attributes:
        kind: The calibration file's kind (``registration``, ``handeye``, ``camera-robot``).
        result: JSON-ready result.
        report: Lines for the user (figures, warnings).
    """

    kind: str
    result: dict[str, object]
    report: list[str]


@dataclass
class Counts:
    used: int = 0
    rejected: Counter[str] = field(default_factory=Counter)

    def reject(self, why: str) -> None:
        self.rejected[why] += 1

    def lines(self, what: str) -> list[str]:
        return [f"  {n} {what} left out: {why}" for why, n in self.rejected.most_common()]


class Procedure:
    """Base of the procedures: the streams read and how far collection is."""

    kind = ""

    def __init__(self, camera: str) -> None:
        self.camera = camera
        self.counts = Counts()
        self.messages: Counter[str] = Counter()
        self.sizes: dict[str, set[tuple[int, int]]] = {}

    def stream(self, suffix: str) -> str:
        """``camera/<camera>/<suffix>``."""
        return f"camera/{self.camera}/{suffix}"

    def inputs(self) -> dict[str, type[Message]]:
        """Stream (relative to the cell) -> message type."""
        raise NotImplementedError

    def add(self, stream: str, msg: Message) -> None:
        """Feed one message of one of :meth:`inputs`' streams."""
        self.messages[stream] += 1
        if isinstance(msg, RawImage):
            self.sizes.setdefault(stream, set()).add((msg.width, msg.height))
        self._add(stream, msg)

    def _add(self, stream: str, msg: Message) -> None:
        raise NotImplementedError

    def samples(self) -> int:
        """Usable samples (views, frames) collected so far."""
        raise NotImplementedError

    def solve(self) -> Solution:
        """The calibration from what was collected.

        Raises:
            CalibrationError: Too little or degenerate input.
        """
        raise NotImplementedError

    def check_sizes(self, stream: str, k: Intrinsics) -> None:
        """Raise if the images of ``stream`` differ in size or from their intrinsics."""
        sizes = self.sizes.get(stream, set())
        if len(sizes) > 1:
            raise CalibrationError(f"{stream}: images have different sizes {sorted(sizes)}")
        for size in sizes:
            check_size(stream, size, k)

    def require(self, *streams: str) -> None:
        """Raise if a needed stream brought no message at all."""
        missing = [s for s in streams if not self.messages[s]]
        if missing:
            raise CalibrationError(f"no messages on {', '.join(missing)}")


def check_size(stream: str, size: tuple[int, int], k: Intrinsics) -> None:
    if size != (k.width, k.height):
        raise CalibrationError(
            f"{stream}: images are {size[0]}x{size[1]} but the camera's intrinsics are for "
            f"{k.width}x{k.height}; mismatched image sizes"
        )


def pose_text(t: Array) -> str:
    p = t[:3, 3] * 1000
    return f"({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm"


class KnownIntrinsics:
    """Intrinsics of a camera: given, or the latest camera_info of its stream."""

    def __init__(self, stream: str, given: Intrinsics | None) -> None:
        self.stream = stream
        self.given = given
        self.latest: Intrinsics | None = None

    def update(self, msg: CameraInfo) -> None:
        self.latest = intrinsics_of(msg, self.stream)

    @property
    def known(self) -> bool:
        return self.given is not None or self.latest is not None

    def get(self) -> Intrinsics:
        k = self.given or self.latest
        if k is None:
            raise CalibrationError(
                f"{self.stream}: no intrinsics (no camera_info message and none given)"
            )
        return k


class RobotFrames(Procedure):
    """Camera frames paired with the robot's joints at their stamps (only while still)."""

    def __init__(
        self,
        camera: str,
        arm: ArmModel,
        max_joint_speed_rad_s: float,
        still_window_s: float,
    ) -> None:
        super().__init__(camera)
        self.arm = arm
        self.track = JointTrack(tuple(j.name for j in arm.config.joints), "robot/joint_state")
        self.max_speed = max_joint_speed_rad_s
        self.window_ns = int(still_window_s * 1e9)

    def joints_at(self, stamp_ns: int) -> Array | None:
        """The joints at a frame's stamp, or None (counted) if unknown or moving."""
        q = self.track.at(stamp_ns)
        if q is None:
            self.counts.reject("no joint state around the frame's stamp")
            return None
        if self.track.speed(stamp_ns, self.window_ns) > self.max_speed:
            self.counts.reject(f"robot moving (> {self.max_speed} rad/s)")
            return None
        return q


def reprojection_px(view: Detection, camera_T_board: Array, k: Intrinsics) -> float:
    from sensors.pinhole import project

    obj = view.object_points.reshape(-1, 3).astype(float)
    p = obj @ camera_T_board[:3, :3].T + camera_T_board[:3, 3]
    u, v = project(k, p)
    img = view.image_points.reshape(-1, 2)
    return float(np.sqrt(np.mean((u - img[:, 0]) ** 2 + (v - img[:, 1]) ** 2)))
