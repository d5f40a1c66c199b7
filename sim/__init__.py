"""The cell simulator. So far: recorded people (Kinect skeleton streams).

Rendered cameras, the robot controller and the physical effect models arrive
with the simulator issue.
"""

from sim.kinect_recordings import (
    KINECT_V1_JOINTS,
    KINECT_V2_JOINTS,
    SkeletonFileError,
    SkeletonRecording,
    load_skeleton_recording,
)

__all__ = [
    "KINECT_V1_JOINTS",
    "KINECT_V2_JOINTS",
    "SkeletonFileError",
    "SkeletonRecording",
    "load_skeleton_recording",
]
