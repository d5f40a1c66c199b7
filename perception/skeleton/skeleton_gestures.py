"""Take and place gestures from a stream of ``Skeletons`` messages: the one detector
([HRI-3D] section 5, :mod:`perception.skeleton.gestures`) per tracked person, whoever
made the skeletons (the depth tracker, a recorded Kinect stream played into the cell,
a recording read back). Pure: time comes from the messages' stamps.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from bus.messages import GestureEvent, Skeletons
from perception.skeleton.gestures import GestureDetector, GestureEventData, GestureSettings

__all__ = ["SkeletonGestures", "gesture_message"]

Array = NDArray[np.float64]


def gesture_message(event: GestureEventData, frame_id: str) -> GestureEvent:
    """The ``human/gestures`` message of a detector's event, its hand in ``frame_id``."""
    return GestureEvent(
        stamp_ns=event.stamp_ns,
        frame_id=frame_id,
        track_id=event.track_id,
        gesture=event.gesture,  # type: ignore[arg-type]
        hand=event.hand,  # type: ignore[arg-type]
        position_m=event.position_m,
        elbow_angle_deg=event.elbow_angle_deg,
    )


class SkeletonGestures:
    """One :class:`GestureDetector` per track id, fed each person's joints.

    Args:
        settings: The detector's settings.
        up: Straight up in the skeletons' frame (``base``: +z; Kinect skeleton space: +y).

    Attributes:
        detectors: Track id -> its detector; a track unseen for longer than
            ``settings.max_gap_s`` is forgotten (its detector would start afresh anyway).
    """

    def __init__(self, settings: GestureSettings | None = None, up: Array | None = None) -> None:
        self.settings = settings or GestureSettings()
        self.up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=float)
        self.detectors: dict[int, GestureDetector] = {}

    def step(self, msg: Skeletons) -> list[GestureEvent]:
        """The gesture events of one skeletons message (in its frame)."""
        out: list[GestureEvent] = []
        for person in msg.people:
            det = self.detectors.get(person.track_id)
            if det is None:
                det = self.detectors[person.track_id] = GestureDetector(self.settings, self.up)
            joints = {str(j.name): np.asarray(j.position_m, dtype=float) for j in person.joints}
            confidence = {str(j.name): j.confidence for j in person.joints}
            for e in det.step(msg.stamp_ns, person.track_id, joints, confidence):
                out.append(gesture_message(e, msg.frame_id))
        gap_ns = self.settings.max_gap_s * 1e9
        for track, det in list(self.detectors.items()):
            if det.last_ns is not None and msg.stamp_ns - det.last_ns > gap_ns:
                del self.detectors[track]
        return out
