"""Bus messages as calibration input: images as arrays, camera_info as intrinsics, and a
joint-state track that gives the robot's joints (and whether it was still) at a frame's stamp.

Shared by the offline procedures (messages read from MCAP) and the online node
(messages from the bus), so both see the same decoding and the same errors.
"""

from __future__ import annotations

import bisect

import cv2
import numpy as np
from numpy.typing import NDArray

from bus.errors import CalibrationError
from bus.messages import CameraInfo, JointState, RawImage
from sensors.pinhole import Intrinsics

__all__ = ["JointTrack", "depth_m", "grey_image", "intrinsics_of", "rgb_image"]

Array = NDArray[np.float64]


def _pixels(img: RawImage, where: str, dtype: str, channels: int) -> NDArray[np.generic]:
    itemsize = np.dtype(dtype).itemsize
    row = img.width * channels * itemsize
    if img.width == 0 or img.height == 0:
        raise CalibrationError(f"{where}: empty image ({img.width}x{img.height})")
    buf = np.frombuffer(img.data, np.uint8).reshape(img.height, img.step)[:, :row]
    out = np.ascontiguousarray(buf).view(dtype).reshape(img.height, img.width, channels)
    return out[..., 0] if channels == 1 else out


def grey_image(img: RawImage, where: str) -> NDArray[np.uint8]:
    """An 8-bit grey image for board detection (mono8, mono16 IR, rgb8 or bgr8).

    A 16-bit IR image is stretched to 8 bits between its 1st and 99th percentiles
    (IR sensors fill only 10 bits or so, and a dim board must still show its corners).

    Raises:
        CalibrationError: Another encoding (``where: encoding ...``) or an empty image.
    """
    if img.encoding == "mono8":
        mono: NDArray[np.uint8] = np.asarray(_pixels(img, where, "u1", 1), dtype=np.uint8)
        return mono
    if img.encoding == "mono16":
        raw = _pixels(img, where, "<u2", 1).astype(np.float64)
        lo, hi = np.percentile(raw, [1.0, 99.0])
        scaled = (raw - lo) * (255.0 / max(hi - lo, 1.0))
        stretched: NDArray[np.uint8] = np.clip(scaled, 0, 255).astype(np.uint8)
        return stretched
    if img.encoding in ("rgb8", "bgr8"):
        code = cv2.COLOR_RGB2GRAY if img.encoding == "rgb8" else cv2.COLOR_BGR2GRAY
        grey: NDArray[np.uint8] = cv2.cvtColor(
            np.asarray(_pixels(img, where, "u1", 3), dtype=np.uint8), code
        )
        return grey
    raise CalibrationError(
        f"{where}: encoding {img.encoding!r} is not an image a board can be found in "
        "(mono8, mono16, rgb8, bgr8)"
    )


def rgb_image(img: RawImage, where: str) -> NDArray[np.uint8]:
    """An RGB-ordered colour image (rgb8 or bgr8).

    Raises:
        CalibrationError: Not a colour encoding.
    """
    if img.encoding not in ("rgb8", "bgr8"):
        raise CalibrationError(f"{where}: encoding {img.encoding!r}, expected rgb8 or bgr8")
    px = np.asarray(_pixels(img, where, "u1", 3), dtype=np.uint8)
    return px if img.encoding == "rgb8" else np.ascontiguousarray(px[..., ::-1])


def depth_m(img: RawImage, where: str) -> Array:
    """Depth in metres (0 = no data) from a 16UC1 (mm) or 32FC1 (m) image.

    Raises:
        CalibrationError: Another encoding.
    """
    if img.encoding == "16UC1":
        return _pixels(img, where, "<u2", 1).astype(np.float64) / 1000.0
    if img.encoding == "32FC1":
        d = _pixels(img, where, "<f4", 1).astype(np.float64)
        return np.where(np.isfinite(d), d, 0.0)
    raise CalibrationError(f"{where}: encoding {img.encoding!r}, expected 16UC1 (mm) or 32FC1")


def intrinsics_of(info: CameraInfo, where: str) -> Intrinsics:
    """The :class:`Intrinsics` of a ``camera_info`` message (plumb-bob or no distortion).

    Raises:
        CalibrationError: A zero size or focal length, or a distortion model it cannot use.
    """
    k = info.K
    if info.distortion_model not in ("plumb_bob", "") and any(info.D):
        raise CalibrationError(
            f"{where}:distortion_model: {info.distortion_model!r}; only plumb_bob is supported"
        )
    d = (tuple(info.D) + (0.0,) * 5)[:5]
    if info.width == 0 or info.height == 0 or k[0] <= 0 or k[4] <= 0:
        raise CalibrationError(
            f"{where}:K: size {info.width}x{info.height}, fx {k[0]}, fy {k[4]}; "
            "need a positive size and focal lengths"
        )
    return Intrinsics(
        width=info.width,
        height=info.height,
        fx=k[0],
        fy=k[4],
        cx=k[2],
        cy=k[5],
        dist=d,  # type: ignore[arg-type]
    )


class JointTrack:
    """Joint states over time: the joints at any stamp, and whether the robot was still.

    Args:
        joint_names: The robot config's joint order; messages may list joints in
            any order but must name them all.
        where: Names the stream in errors (``file:key``).
    """

    def __init__(self, joint_names: tuple[str, ...], where: str) -> None:
        self.joint_names = joint_names
        self.where = where
        self._stamps: list[int] = []
        self._q: list[Array] = []
        self._order: tuple[tuple[str, ...], list[int]] | None = None

    def __len__(self) -> int:
        return len(self._stamps)

    def add(self, msg: JointState) -> None:
        """Add one joint state (out-of-order stamps are inserted in place).

        Raises:
            CalibrationError: The message does not name the robot's joints.
        """
        if self._order is None or self._order[0] != msg.names:
            missing = [n for n in self.joint_names if n not in msg.names]
            if missing:
                raise CalibrationError(
                    f"{self.where}:names: {list(msg.names)} lacks the robot's joints {missing}"
                )
            self._order = (msg.names, [msg.names.index(n) for n in self.joint_names])
        q = np.asarray(msg.position_rad, dtype=float)[self._order[1]]
        i = bisect.bisect(self._stamps, msg.stamp_ns)
        self._stamps.insert(i, msg.stamp_ns)
        self._q.insert(i, q)

    def at(self, stamp_ns: int, max_gap_ns: int = 100_000_000) -> Array | None:
        """Joints at ``stamp_ns``, linearly interpolated; None outside the track or across a
        gap longer than ``max_gap_ns`` (a dropped stream must not be bridged)."""
        s = self._stamps
        i = bisect.bisect_left(s, stamp_ns)
        if i < len(s) and s[i] == stamp_ns:
            return self._q[i]
        if i == 0 or i == len(s) or s[i] - s[i - 1] > max_gap_ns:
            return None
        w = (stamp_ns - s[i - 1]) / (s[i] - s[i - 1])
        q: Array = self._q[i - 1] * (1 - w) + self._q[i] * w
        return q

    def speed(self, stamp_ns: int, window_ns: int) -> float:
        """Largest joint speed (rad/s, finite differences) within ``window_ns`` of the stamp;
        infinite when fewer than two states fall in the window."""
        s = self._stamps
        lo = bisect.bisect_left(s, stamp_ns - window_ns)
        hi = bisect.bisect_right(s, stamp_ns + window_ns)
        if hi - lo < 2:
            return float("inf")
        q = np.array(self._q[lo:hi])
        dt = np.diff(np.array(s[lo:hi], dtype=float)) / 1e9
        dt = np.maximum(dt, 1e-9)
        return float((np.abs(np.diff(q, axis=0)) / dt[:, None]).max())
