"""The arm tracker: end-effector markers -> per-point Kalman filters -> pose -> joints."""

from services.arm_tracker.core import ArmTrackerCore, TrackerEstimate
from services.arm_tracker.markers import (
    MarkerBlob,
    MarkerMeasurement,
    find_marker_blobs,
    measure_markers,
)

__all__ = [
    "ArmTrackerCore",
    "MarkerBlob",
    "MarkerMeasurement",
    "TrackerEstimate",
    "find_marker_blobs",
    "measure_markers",
]
