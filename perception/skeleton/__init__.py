"""The skeleton tracker: people from depth geometry (no neural network), a capsule body
tree fitted per frame, per-joint Kalman filters, take/place gestures."""

from perception.skeleton.core import (
    OUTPUT_JOINTS,
    PersonEstimate,
    SkeletonCore,
    SkeletonFrame,
    TrackerSettings,
)

__all__ = ["OUTPUT_JOINTS", "PersonEstimate", "SkeletonCore", "SkeletonFrame", "TrackerSettings"]
