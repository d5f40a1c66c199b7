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
        skipped: Malformed lines skipped (``file:line:column: problem``), when loaded
            with ``skip_malformed``.
    """

    name: str
    layout: Layout
    joint_names: tuple[str, ...]
    t_ns: NDArray[np.int64]
    positions_m: NDArray[np.float64]
    confidence: NDArray[np.float64]
    skipped: tuple[str, ...] = ()

    @property
    def duration_s(self) -> float:
        """Time from the first to the last frame."""
        return float(self.t_ns[-1] - self.t_ns[0]) / 1e9 if len(self.t_ns) else 0.0

    def person_present(self) -> NDArray[np.bool_]:
        """Frames in which the sensor reported a person (any joint present), shape (N,)."""
        return np.asarray(self.confidence.max(axis=1) > 0)


def _parse_rows(
    path: Path, sep: str | None, bad: list[SkeletonFileError] | None = None
) -> tuple[list[list[float]], list[int]]:
    """Rows of numbers and their line numbers; a bad line raises, or with ``bad`` given
    is appended to it and skipped."""
    rows: list[list[float]] = []
    linenos: list[int] = []
    with open(path, encoding="ascii", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            text = line.strip()
            if not text:
                continue
            fields = text.split(sep)
            if sep == "," and fields and fields[-1] == "":
                fields = fields[:-1]  # KinectReader ends each line with a comma
            row = []
            try:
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
            except SkeletonFileError as exc:
                if bad is None:
                    raise
                bad.append(exc)
                continue
            rows.append(row)
            linenos.append(lineno)
    return rows, linenos


def _check_width(
    path: Path,
    rows: list[list[float]],
    linenos: list[int],
    width: int,
    layout: str,
    bad: list[SkeletonFileError] | None = None,
) -> tuple[list[list[float]], list[int]]:
    kept: list[list[float]] = []
    kept_lines: list[int] = []
    for row, lineno in zip(rows, linenos, strict=True):
        if len(row) != width:
            exc = SkeletonFileError(
                str(path), lineno, len(row), f"{len(row)} columns, the {layout} layout has {width}"
            )
            if bad is None:
                raise exc
            bad.append(exc)
            continue
        kept.append(row)
        kept_lines.append(lineno)
    return kept, kept_lines


def _check_time(
    path: Path, t: NDArray[np.int64], linenos: list[int], bad: list[SkeletonFileError] | None
) -> NDArray[np.bool_]:
    """Rows to keep: each timestamp must exceed the last kept one."""
    keep = np.ones(len(t), dtype=bool)
    last: int | None = None
    for i, ti in enumerate(t.tolist()):
        if last is not None and ti <= last:
            exc = SkeletonFileError(str(path), linenos[i], 1, "timestamp does not increase")
            if bad is None:
                raise exc
            bad.append(exc)
            keep[i] = False
            continue
        last = ti
    return keep


def load_skeleton_recording(path: str | Path, *, skip_malformed: bool = False) -> SkeletonRecording:
    """Load a Kinect skeleton recording, detecting its layout.

    Args:
        path: The recording.
        skip_malformed: Skip malformed lines (not numbers, wrong column count, a
            timestamp that does not increase) instead of raising; they are listed in
            :attr:`SkeletonRecording.skipped`.

    Raises:
        SkeletonFileError: A malformed line (unless skipped) or a layout it does not know.
        HricellError: The file is missing or empty, or no line is valid.
    """
    p = Path(path)
    if not p.is_file():
        raise HricellError(f"{p}: no such skeleton recording")
    with open(p, encoding="ascii", errors="replace") as f:
        first = f.readline()
    if not first.strip():
        raise HricellError(f"{p}: empty skeleton recording")
    bad: list[SkeletonFileError] | None = [] if skip_malformed else None
    if "," in first:
        names, layout, unit = KINECT_V2_JOINTS, "kinect_v2_reader", 100  # 100-ns ticks
        rows, lines = _parse_rows(p, ",", bad)
        rows, lines = _check_width(
            p, rows, lines, 1 + 4 * len(names), "Kinect v2 KinectReader", bad
        )
    else:
        names, layout, unit = KINECT_V1_JOINTS, "kinect_v1_msrc12", 1000  # microseconds
        rows, lines = _parse_rows(p, None, bad)
        rows, lines = _check_width(p, rows, lines, 1 + 4 * len(names), "Kinect v1 MSRC-12", bad)
    if not rows:
        first_bad = f"; the first: {bad[0]}" if bad else ""
        raise HricellError(f"{p}: no valid skeleton line ({len(bad or ())} malformed{first_bad})")
    a = np.asarray(rows)
    t = ((a[:, 0] - a[0, 0]) * unit).astype(np.int64)
    keep = _check_time(p, t, lines, bad)
    a, t = a[keep], t[keep]
    per_joint = a[:, 1:].reshape(len(a), len(names), 4)
    if layout == "kinect_v2_reader":
        state = per_joint[:, :, 3]
        confidence = np.select([state >= 2, state >= 1], [1.0, 0.5], 0.0)
    else:
        # All-zero frames have no skeleton; w = 1 marks a valid joint.
        confidence = np.where(per_joint[:, :, 3] > 0, 1.0, 0.0)
    return SkeletonRecording(
        name=p.stem,
        layout=layout,  # type: ignore[arg-type]
        joint_names=names,
        t_ns=t,
        positions_m=np.ascontiguousarray(per_joint[:, :, :3]),
        confidence=confidence,
        skipped=tuple(str(e) for e in bad or ()),
    )
