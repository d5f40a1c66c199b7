"""ChArUco boards: the spec string users type, and detection in images."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from bus.errors import CalibrationError

__all__ = ["BoardSpec", "Detection", "detect"]

#: The minimum number of ChArUco corners for a usable view (a homography needs 4; 6 is safer).
MIN_CORNERS = 6


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board.

    Attributes:
        squares_x: Squares along x.
        squares_y: Squares along y.
        square_m: Checker square side, metres.
        marker_m: ArUco marker side, metres.
        dictionary: OpenCV ArUco dictionary name, e.g. ``DICT_4X4_50``.
    """

    squares_x: int
    squares_y: int
    square_m: float
    marker_m: float
    dictionary: str

    @classmethod
    def parse(cls, text: str) -> BoardSpec:
        """Parse ``squares_x=7,squares_y=5,square_m=0.030,marker_m=0.022,dict=DICT_4X4_50``.

        Raises:
            CalibrationError: A key is missing, unknown, or a value is invalid.
        """
        fields: dict[str, str] = {}
        for part in text.split(","):
            key, sep, value = part.partition("=")
            if not sep:
                raise CalibrationError(f"board spec: {part!r} is not key=value")
            fields[key.strip()] = value.strip()
        need = ("squares_x", "squares_y", "square_m", "marker_m", "dict")
        unknown = sorted(set(fields) - set(need))
        missing = [k for k in need if k not in fields]
        if unknown or missing:
            raise CalibrationError(
                f"board spec: missing {missing or 'nothing'}, unknown {unknown or 'nothing'}; "
                f"keys are {', '.join(need)}"
            )
        try:
            spec = cls(
                int(fields["squares_x"]),
                int(fields["squares_y"]),
                float(fields["square_m"]),
                float(fields["marker_m"]),
                fields["dict"],
            )
        except ValueError as exc:
            raise CalibrationError(f"board spec: {exc}") from None
        if spec.squares_x < 2 or spec.squares_y < 2:
            raise CalibrationError(
                f"board spec: {spec.squares_x}x{spec.squares_y} squares; need >= 2x2"
            )
        if not 0 < spec.marker_m < spec.square_m:
            raise CalibrationError(
                f"board spec: marker_m = {spec.marker_m} must be in (0, square_m = {spec.square_m})"
            )
        if not hasattr(cv2.aruco, spec.dictionary):
            raise CalibrationError(f"board spec: unknown ArUco dictionary {spec.dictionary!r}")
        return spec

    def board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV board object."""
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_m, self.marker_m, dictionary
        )


@dataclass(frozen=True)
class Detection:
    """Board corners found in one image: 3D on the board (m) and 2D in the image (px)."""

    name: str
    object_points: NDArray[np.float32]
    image_points: NDArray[np.float32]
    image_size: tuple[int, int]


def detect(spec: BoardSpec, image: NDArray[np.uint8], name: str) -> Detection:
    """Find the board's ChArUco corners in a grey or colour image.

    Raises:
        CalibrationError: The board is not found (or too few corners are).
    """
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    board = spec.board()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(grey)
    n = 0 if ids is None else len(ids)
    if n < MIN_CORNERS:
        raise CalibrationError(f"{name}: board not found ({n} ChArUco corners, need {MIN_CORNERS})")
    obj, img = board.matchImagePoints(corners, ids)
    return Detection(
        name, obj.astype(np.float32), img.astype(np.float32), (grey.shape[1], grey.shape[0])
    )
