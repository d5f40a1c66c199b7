"""Camera frames as bus messages: depth (16UC1 mm), colour (rgb8), their camera_info
and the depth's decimated point cloud.

One place builds them, for the simulator's cameras and for the real-camera drivers,
and one place turns them back into arrays (:func:`depth_m`, :func:`rgb_pixels`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from bus.messages import CameraInfo, FoxgloveTime, Message, PointCloud, RawImage
from sensors.pinhole import Intrinsics, undistort

__all__ = [
    "camera_info_message",
    "depth_m",
    "depth_mm",
    "frame_messages",
    "point_cloud_message",
    "rgb_pixels",
]


def camera_info_message(k: Intrinsics, stamp_ns: int, frame_id: str) -> CameraInfo:
    """The ``camera_info`` message (``foxglove.CameraCalibration``) of intrinsics ``k``."""
    return CameraInfo(
        stamp_ns=stamp_ns,
        timestamp=FoxgloveTime.from_ns(stamp_ns),
        frame_id=frame_id,
        width=k.width,
        height=k.height,
        distortion_model="plumb_bob",
        D=k.dist,
        K=tuple(k.matrix().ravel().tolist()),
        P=(k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0),
    )


def _image(stamp_ns: int, frame_id: str, pixels: NDArray[np.generic], encoding: str) -> RawImage:
    h, w = pixels.shape[:2]
    return RawImage(
        stamp_ns=stamp_ns,
        timestamp=FoxgloveTime.from_ns(stamp_ns),
        frame_id=frame_id,
        width=w,
        height=h,
        encoding=encoding,  # type: ignore[arg-type]
        step=pixels.strides[0],
        data=pixels.tobytes(),
    )


def point_cloud_message(
    k: Intrinsics, stamp_ns: int, frame_id: str, depth_mm: NDArray[np.uint16], stride_px: int
) -> PointCloud:
    """The points of every ``stride_px``-th pixel of every ``stride_px``-th row of a
    depth image (0 = no data: no point), in the camera's frame, metres (float32).

    Args:
        k: The depth camera's intrinsics (distortion undone, as
            :func:`sensors.pinhole.backproject_depth` does).
        stamp_ns: The frame's stamp.
        frame_id: The depth camera's frame (``<camera>_depth``).
        depth_mm: The depth image, (H, W), millimetres.
        stride_px: Keep one pixel in ``stride_px`` along each axis (640 x 480 at 16:
            at most 1200 points, 14 KB).
    """
    v, u = np.mgrid[0 : depth_mm.shape[0] : stride_px, 0 : depth_mm.shape[1] : stride_px]
    z = depth_mm[v, u].astype(np.float64) / 1000.0
    seen = z > 0
    xd, yd = (u[seen] - k.cx) / k.fx, (v[seen] - k.cy) / k.fy
    xn, yn = undistort(xd, yd, k.dist) if k.distorted else (xd, yd)
    zs = z[seen]
    xyz = np.stack([xn * zs, yn * zs, zs], axis=-1).astype("<f4")
    return PointCloud(
        stamp_ns=stamp_ns,
        timestamp=FoxgloveTime.from_ns(stamp_ns),
        frame_id=frame_id,
        data=xyz.tobytes(),
    )


def frame_messages(
    name: str,
    stamp_ns: int,
    depth_mm: NDArray[np.uint16] | None,
    k_depth: Intrinsics | None,
    rgb: NDArray[np.uint8] | None,
    k_rgb: Intrinsics | None,
    points_stride_px: int | None = None,
) -> list[tuple[str, Message]]:
    """``(stream, message)`` pairs of one frame (depth and/or colour) of camera ``name``;
    with ``points_stride_px``, also the depth's decimated point cloud
    (:func:`point_cloud_message`, on ``camera/<name>/points``)."""
    out: list[tuple[str, Message]] = []
    if depth_mm is not None and k_depth is not None:
        fid = f"{name}_depth"
        d = np.ascontiguousarray(depth_mm, dtype="<u2")
        out.append((f"camera/{name}/depth", _image(stamp_ns, fid, d, "16UC1")))
        out.append((f"camera/{name}/camera_info", camera_info_message(k_depth, stamp_ns, fid)))
        if points_stride_px is not None:
            cloud = point_cloud_message(k_depth, stamp_ns, fid, d, points_stride_px)
            out.append((f"camera/{name}/points", cloud))
    if rgb is not None and k_rgb is not None:
        fid = f"{name}_rgb"
        c = np.ascontiguousarray(rgb, dtype=np.uint8)
        out.append((f"camera/{name}/rgb", _image(stamp_ns, fid, c, "rgb8")))
        out.append((f"camera/{name}/rgb_camera_info", camera_info_message(k_rgb, stamp_ns, fid)))
    return out


def depth_mm(msg: RawImage) -> NDArray[np.uint16]:
    """A ``16UC1`` depth message as millimetres (H, W), 0 = no data (row padding
    honoured; a read-only view of the message when unpadded).

    Raises:
        ValueError: Not a 16UC1 image.
    """
    if msg.encoding != "16UC1":
        raise ValueError(f"depth image encoding {msg.encoding!r}, expected '16UC1'")
    rows = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.step)[:, : 2 * msg.width]
    mm: NDArray[np.uint16] = np.ascontiguousarray(rows).view("<u2")
    return mm


def depth_m(msg: RawImage, shift_m: float = 0.0) -> NDArray[np.float64]:
    """A ``16UC1`` depth message as metres (H, W), 0 = no data (row padding honoured).

    Args:
        msg: The depth image.
        shift_m: A calibrated constant added to every valid reading (a Kinect v2's
            ``depthShift``, :mod:`sensors.calibration.iai_kinect2`); pixels without
            data stay 0, and a reading the shift would take to 0 or below is no data.

    Raises:
        ValueError: Not a 16UC1 image.
    """
    mm = depth_mm(msg)
    out: NDArray[np.float64] = mm / 1000.0
    if shift_m:
        out = np.where(mm > 0, out + shift_m, 0.0)
        out[out <= 0.0] = 0.0
    return out


def rgb_pixels(msg: RawImage) -> NDArray[np.uint8]:
    """An ``rgb8`` colour message as (H, W, 3) pixels (a read-only view when unpadded).

    Raises:
        ValueError: Not an rgb8 image.
    """
    if msg.encoding != "rgb8":
        raise ValueError(f"colour image encoding {msg.encoding!r}, expected 'rgb8'")
    rows = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.step)[:, : 3 * msg.width]
    px: NDArray[np.uint8] = rows.reshape(msg.height, msg.width, 3)
    return px
