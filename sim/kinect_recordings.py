"""Recorded Kinect skeleton streams (Kinect v1 MSRC-12 and Kinect v2 KinectReader layouts).

Both layouts are one frame per line, a timestamp then per-joint values, no
header (see docs/recording-format.md). Joint names are mapped onto hricell's
Kinect-SDK set (:data:`bus.messages.JOINT_NAMES`). Coordinates stay in the
sensor's skeleton space: metres, +Y up, +Z away from the sensor, +X to the
sensor's left (a right-handed frame).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from bus.errors import HricellError
from bus.messages import JOINT_NAMES

__all__ = [
    "KINECT_V1_JOINTS",
    "KINECT_V2_JOINTS",
    "SkeletonFileError",
    "SkeletonRecording",
    "load_skeleton_recording",
]

#: Kinect SDK v1 NUI_SKELETON_POSITION_INDEX order, as hricell names.
KINECT_V1_JOINTS: tuple[str, ...] = (
    "spine_base",  # HipCenter
    "spine_mid",  # Spine
    "spine_shoulder",  # ShoulderCenter
    "head",
    "shoulder_left",
    "elbow_left",
    "wrist_left",
    "hand_left",
    "shoulder_right",
    "elbow_right",
    "wrist_right",
    "hand_right",
    "hip_left",
    "knee_left",
    "ankle_left",
    "foot_left",
    "hip_right",
    "knee_right",
    "ankle_right",
    "foot_right",
)

#: Kinect SDK v2 JointType order: the order hricell's joint names are defined in.
KINECT_V2_JOINTS: tuple[str, ...] = JOINT_NAMES

Layout = Literal["kinect_v1_msrc12", "kinect_v2_reader"]


class SkeletonFileError(HricellError):
    """A skeleton recording line is malformed (``file:line:column: problem``)."""

    def __init__(self, path: str, line: int, column: int, problem: str) -> None:
        self.path, self.line, self.column, self.problem = path, line, column, problem
        super().__init__(f"{path}:{line}:{column}: {problem}")


@dataclass(frozen=True)
class SkeletonRecording:
    """One person's recorded skeleton stream.

    Attributes:
        name: File stem.
        layout: Which file layout it came from.
        joint_names: Names of the joint columns.
        t_ns: Frame times relative to the first frame, nanoseconds, shape (N,).
        positions_m: Joint positions in skeleton space, metres, shape (N, J, 3).
        confidence: Per joint: 1 tracked, 0.5 inferred, 0 absent, shape (N, J).
    """

    name: str
    layout: Layout
    joint_names: tuple[str, ...]
    t_ns: NDArray[np.int64]
    positions_m: NDArray[np.float64]
    confidence: NDArray[np.float64]

    @property
    def duration_s(self) -> float:
        """Time from the first to the last frame."""
        return float(self.t_ns[-1] - self.t_ns[0]) / 1e9 if len(self.t_ns) else 0.0

    def person_present(self) -> NDArray[np.bool_]:
        """Frames in which the sensor reported a person (any joint present), shape (N,)."""
        return np.asarray(self.confidence.max(axis=1) > 0)


def _parse_rows(path: Path, sep: str | None) -> list[list[float]]:
    rows: list[list[float]] = []
    with open(path, encoding="ascii", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            text = line.strip()
            if not text:
                continue
            fields = text.split(sep)
            if sep == "," and fields and fields[-1] == "":
                fields = fields[:-1]  # KinectReader ends each line with a comma
            row = []
            for col, field in enumerate(fields, start=1):
                try:
                    value = float(field)
                except ValueError:
                    raise SkeletonFileError(
                        str(path), lineno, col, f"{field!r} is not a number"
                    ) from None
                if not np.isfinite(value):
                    raise SkeletonFileError(str(path), lineno, col, f"{field!r} is not finite")
                row.append(value)
            rows.append(row)
    return rows


def _check_width(path: Path, rows: list[list[float]], width: int, layout: str) -> None:
    for i, row in enumerate(rows, start=1):
        if len(row) != width:
            raise SkeletonFileError(
                str(path), i, len(row), f"{len(row)} columns, the {layout} layout has {width}"
            )


def _check_time(path: Path, t: NDArray[np.int64]) -> None:
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        i = int(bad[0]) + 2
        raise SkeletonFileError(str(path), i, 1, "timestamp does not increase")


def load_skeleton_recording(path: str | Path) -> SkeletonRecording:
    """Load a Kinect skeleton recording, detecting its layout.

    Raises:
        SkeletonFileError: A malformed line or a layout it does not know.
        HricellError: The file is missing or empty.
    """
    p = Path(path)
    if not p.is_file():
        raise HricellError(f"{p}: no such skeleton recording")
    with open(p, encoding="ascii", errors="replace") as f:
        first = f.readline()
    if not first.strip():
        raise HricellError(f"{p}: empty skeleton recording")
    if "," in first:
        rows = _parse_rows(p, ",")
        _check_width(p, rows, 1 + 4 * len(KINECT_V2_JOINTS), "Kinect v2 KinectReader")
        a = np.asarray(rows)
        t = ((a[:, 0] - a[0, 0]) * 100).astype(np.int64)  # 100-ns ticks
        names, layout = KINECT_V2_JOINTS, "kinect_v2_reader"
        per_joint = a[:, 1:].reshape(len(a), len(names), 4)
        state = per_joint[:, :, 3]
        confidence = np.select([state >= 2, state >= 1], [1.0, 0.5], 0.0)
    else:
        rows = _parse_rows(p, None)
        _check_width(p, rows, 1 + 4 * len(KINECT_V1_JOINTS), "Kinect v1 MSRC-12")
        a = np.asarray(rows)
        t = ((a[:, 0] - a[0, 0]) * 1000).astype(np.int64)  # microseconds
        names, layout = KINECT_V1_JOINTS, "kinect_v1_msrc12"
        per_joint = a[:, 1:].reshape(len(a), len(names), 4)
        # All-zero frames have no skeleton; w = 1 marks a valid joint.
        confidence = np.where(per_joint[:, :, 3] > 0, 1.0, 0.0)
    _check_time(p, t)
    return SkeletonRecording(
        name=p.stem,
        layout=layout,  # type: ignore[arg-type]
        joint_names=names,
        t_ns=t,
        positions_m=np.ascontiguousarray(per_joint[:, :, :3]),
        confidence=confidence,
    )
