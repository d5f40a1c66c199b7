"""Depth cameras as the cell models them: lenses and distortion, Kinect depth from
disparity and its error, camera frame messages, and the Kinect recordings' readers.

Used by the simulator, the trackers, calibration and the AR overlay alike; it knows
nothing of any of them.
"""

from sensors.camera import CameraMount
from sensors.camera_frames import (
    camera_info_message,
    depth_m,
    depth_mm,
    frame_messages,
    point_cloud_message,
    rgb_pixels,
)
from sensors.depth_error import PIXEL_SIGMA_PX, depth_sigma_m, point_covariance
from sensors.kinect import (
    CELL_T_SKELETON_SENSOR,
    KINECT_V1_DEPTH,
    KINECT_V1_RGB,
    RGB_T_DEPTH_MATRIX,
    kinect_rgb_T_depth,
    placement_of,
)
from sensors.kinect_recordings import (
    KINECT_V1_JOINTS,
    KINECT_V2_JOINTS,
    SkeletonFileError,
    SkeletonRecording,
    load_skeleton_recording,
)
from sensors.pinhole import Intrinsics, backproject_depth, distort, pixel_rays, project, undistort

__all__ = [
    "CELL_T_SKELETON_SENSOR",
    "KINECT_V1_DEPTH",
    "KINECT_V1_JOINTS",
    "KINECT_V1_RGB",
    "KINECT_V2_JOINTS",
    "PIXEL_SIGMA_PX",
    "RGB_T_DEPTH_MATRIX",
    "CameraMount",
    "Intrinsics",
    "SkeletonFileError",
    "SkeletonRecording",
    "backproject_depth",
    "camera_info_message",
    "depth_m",
    "depth_mm",
    "depth_sigma_m",
    "distort",
    "frame_messages",
    "kinect_rgb_T_depth",
    "load_skeleton_recording",
    "pixel_rays",
    "placement_of",
    "point_cloud_message",
    "point_covariance",
    "project",
    "rgb_pixels",
    "undistort",
]
