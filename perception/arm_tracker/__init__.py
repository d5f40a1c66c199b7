"""The arm tracker: end-effector markers -> per-point Kalman filters -> pose -> joints,
and the joint-space EKF with the encoders, over one or more cameras."""

from perception.arm_tracker.core import (
    ArmTrackerCore,
    ArmTrackerSettings,
    TrackerCamera,
    TrackerEstimate,
)
from perception.arm_tracker.joint_ekf import EkfSettings, FusedEstimate, JointSpaceEKF
from perception.arm_tracker.markers import (
    MarkerBlob,
    MarkerMeasurement,
    combine_measurements,
    find_marker_blobs,
    measure_markers,
)

__all__ = [
    "ArmTrackerCore",
    "ArmTrackerSettings",
    "EkfSettings",
    "FusedEstimate",
    "JointSpaceEKF",
    "MarkerBlob",
    "MarkerMeasurement",
    "TrackerCamera",
    "TrackerEstimate",
    "combine_measurements",
    "find_marker_blobs",
    "measure_markers",
]
