"""Camera messages, laid out as Foxglove's schemas so recordings open in Foxglove.

Field names follow ``foxglove.RawImage``, ``foxglove.CompressedImage``,
``foxglove.CameraCalibration`` and ``foxglove.PointCloud``; hricell adds ``stamp_ns``
(the canonical stamp, equal to ``timestamp``) and ``schema_version``.
"""

from __future__ import annotations

from typing import ClassVar, Literal

from bus.messages.base import FoxgloveTime, Message, NonNegInt, check_finite, check_len

__all__ = [
    "IMAGE_ENCODINGS",
    "POINT_STRIDE_B",
    "CameraInfo",
    "CompressedImage",
    "PointCloud",
    "RawImage",
]

#: Bytes per pixel of each supported raw encoding.
IMAGE_ENCODINGS: dict[str, int] = {
    "mono8": 1,
    "mono16": 2,
    "16UC1": 2,
    "32FC1": 4,
    "rgb8": 3,
    "bgr8": 3,
}


class _Stamped(Message, frozen=True, kw_only=True):
    timestamp: FoxgloveTime

    def _check_stamp(self) -> None:
        if self.timestamp.to_ns() != self.stamp_ns:
            raise ValueError(
                f"timestamp ({self.timestamp.to_ns()} ns) differs from "
                f"stamp_ns ({self.stamp_ns} ns)"
            )


class RawImage(_Stamped, frozen=True, kw_only=True):
    """An uncompressed image; depth is ``16UC1`` in millimetres (0 = no data).

    Attributes:
        width: Pixels per row.
        height: Rows.
        encoding: One of :data:`IMAGE_ENCODINGS`.
        step: Bytes per row (>= width * bytes per pixel).
        data: Row-major pixels, little-endian, ``step * height`` bytes.
    """

    SCHEMA: ClassVar[str] = "foxglove.RawImage"

    width: NonNegInt
    height: NonNegInt
    encoding: Literal["mono8", "mono16", "16UC1", "32FC1", "rgb8", "bgr8"]
    step: NonNegInt
    data: bytes

    def __post_init__(self) -> None:
        self._check_stamp()
        bpp = IMAGE_ENCODINGS[self.encoding]
        if self.step < self.width * bpp:
            raise ValueError(
                f"step = {self.step} B < width * {bpp} B = {self.width * bpp} B for {self.encoding}"
            )
        if len(self.data) != self.step * self.height:
            raise ValueError(
                f"data has {len(self.data)} B, expected step * height = {self.step * self.height} B"
            )


class CompressedImage(_Stamped, frozen=True, kw_only=True):
    """A compressed image (``format`` is ``jpeg`` or ``png``)."""

    SCHEMA: ClassVar[str] = "foxglove.CompressedImage"

    format: Literal["jpeg", "png"]
    data: bytes

    def __post_init__(self) -> None:
        self._check_stamp()


class CameraInfo(_Stamped, frozen=True, kw_only=True):
    """Intrinsics of one camera (``foxglove.CameraCalibration`` layout).

    Attributes:
        width: Image width in pixels.
        height: Image height in pixels.
        distortion_model: ``plumb_bob`` (OpenCV k1, k2, p1, p2, k3) or ``rational_polynomial``.
        D: Distortion coefficients.
        K: 3x3 intrinsic matrix, row-major, pixels.
        R: 3x3 rectification matrix, row-major.
        P: 3x4 projection matrix, row-major, pixels.
    """

    SCHEMA: ClassVar[str] = "foxglove.CameraCalibration"

    width: NonNegInt
    height: NonNegInt
    distortion_model: Literal["plumb_bob", "rational_polynomial", ""] = "plumb_bob"
    D: tuple[float, ...] = ()
    K: tuple[float, ...]
    R: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    P: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        self._check_stamp()
        check_len("K", self.K, 9, "3x3 row-major")
        check_len("R", self.R, 9, "3x3 row-major")
        if self.P:
            check_len("P", self.P, 12, "3x4 row-major")
        for name in ("D", "K", "R", "P"):
            check_finite(name, getattr(self, name))
        if self.K[0] <= 0 or self.K[4] <= 0:
            raise ValueError(f"focal lengths K[0] = {self.K[0]}, K[4] = {self.K[4]} must be > 0")


#: Bytes per point of a :class:`PointCloud`: x, y, z as little-endian float32.
POINT_STRIDE_B = 12


class PointCloud(_Stamped, frozen=True, kw_only=True):
    """Points seen by a depth camera, in its frame (``foxglove.PointCloud``, with the
    pose at the frame's origin and the fields ``x``, ``y``, ``z`` as float32 at offsets
    0, 4, 8: the one layout hricell writes and reads).

    Attributes:
        data: ``POINT_STRIDE_B`` bytes per point, x, y, z in metres, little-endian
            float32.
    """

    SCHEMA: ClassVar[str] = "foxglove.PointCloud"

    data: bytes

    def __post_init__(self) -> None:
        self._check_stamp()
        if len(self.data) % POINT_STRIDE_B:
            raise ValueError(
                f"data has {len(self.data)} B, not a whole number of "
                f"{POINT_STRIDE_B} B points (x, y, z float32)"
            )

    @property
    def points(self) -> int:
        """How many points the cloud holds."""
        return len(self.data) // POINT_STRIDE_B
