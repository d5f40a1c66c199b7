"""The skeleton tracker: people from depth geometry (no neural network), a capsule body
tree fitted per frame, per-joint Kalman filters, take/place gestures."""

from perception.skeleton.core import (
    OUTPUT_JOINTS,
    PersonEstimate,
    SkeletonCore,
    SkeletonFrame,
    TrackerSettings,
)
from perception.skeleton.gestures import GestureSettings
from perception.skeleton.skeleton_gestures import SkeletonGestures, gesture_message

__all__ = [
    "OUTPUT_JOINTS",
    "GestureSettings",
    "PersonEstimate",
    "SkeletonCore",
    "SkeletonFrame",
    "SkeletonGestures",
    "TrackerSettings",
    "gesture_message",
]
