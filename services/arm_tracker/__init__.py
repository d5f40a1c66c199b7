"""The arm tracker service: marker images and joint states in, the arm's estimated pose
out (the tracker itself is :mod:`perception.arm_tracker`)."""

from services.arm_tracker.cameras import (
    CameraCalibration,
    tracker_camera,
    tracker_camera_from_files,
)
from services.arm_tracker.node import ArmTrackerNode, ArmTrackerServiceSettings

__all__ = [
    "ArmTrackerNode",
    "ArmTrackerServiceSettings",
    "CameraCalibration",
    "tracker_camera",
    "tracker_camera_from_files",
]
