"""AR overlay core: virtual parts placed by gesture, collision checks, drawing.

Pure and I/O-free; the ``ar_overlay`` service wraps it (docs/ar-overlay.md).
"""

from ar_overlay.config import ArSettings, FixedBox, PartSpec, TargetPose
from ar_overlay.geometry import Box, box_box_overlap, box_capsule_distance, point_box_distance
from ar_overlay.overlay import DrawnPart, OverlayRenderer
from ar_overlay.real_parts import RealPart, RealPartDetector
from ar_overlay.session import ArSession, PartEvent, VirtualPart

__all__ = [
    "ArSession",
    "ArSettings",
    "Box",
    "DrawnPart",
    "FixedBox",
    "OverlayRenderer",
    "PartEvent",
    "PartSpec",
    "RealPart",
    "RealPartDetector",
    "TargetPose",
    "VirtualPart",
    "box_box_overlap",
    "box_capsule_distance",
    "point_box_distance",
]
