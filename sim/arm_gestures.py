"""Scripted arm gestures over a played person ([HRI-3D] section 5's take and place).

A recorded body walks as recorded; during a scripted gesture one arm is posed
instead, blended in and out over ``blend_s`` so the tracker sees a movement, not
a jump:

* ``take``: the upper arm down at the side, the forearm level, forward and out (the
  elbow at about 90 degrees, holding a tray);
* ``place``: the whole arm stretched forward, ``place_pitch_rad`` below level.

The body's forward direction is the person's heading; bone lengths are their own.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
import numpy as np
from numpy.typing import NDArray

__all__ = ["ScriptedGesture", "pose_arm"]

Array = NDArray[np.float64]


class ScriptedGesture(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One gesture made by a simulated person.

    Attributes:
        track_id: The person (their ``PersonSpec.track_id``).
        start_s: When the pose is reached (cell time).
        gesture: ``take`` or ``place``.
        hand: Which arm.
        hold_s: How long the pose is held.
        blend_s: Time to move into and out of it.
        place_pitch_rad: How far below level a stretched arm points.
    """

    track_id: int
    start_s: Annotated[float, msgspec.Meta(ge=0.0)]
    gesture: Literal["take", "place"]
    hand: Literal["left", "right"] = "right"
    hold_s: Annotated[float, msgspec.Meta(gt=0.0)] = 1.5
    blend_s: Annotated[float, msgspec.Meta(gt=0.0)] = 0.4
    place_pitch_rad: float = 0.5

    def weight(self, t_s: float) -> float:
        """How much of the pose is applied at ``t_s`` (0 = none, 1 = all)."""
        a, b = self.start_s - self.blend_s, self.start_s + self.hold_s
        if t_s <= a or t_s >= b + self.blend_s:
            return 0.0
        if t_s < self.start_s:
            return (t_s - a) / self.blend_s
        if t_s > b:
            return 1.0 - (t_s - b) / self.blend_s
        return 1.0


_ARM = ("elbow", "wrist", "hand", "hand_tip", "thumb")


def pose_arm(
    joints: dict[str, Array], g: ScriptedGesture, weight: float, heading_rad: float
) -> dict[str, Array]:
    """``joints`` with ``g``'s arm moved ``weight`` of the way to its pose.

    Args:
        joints: The person's joints, base frame.
        g: The gesture.
        weight: How far into the pose (0-1).
        heading_rad: Where the person faces (their walk's heading): the shoulder line
            of a recorded body is too noisy to say.
    """
    side = g.hand
    needed = (f"shoulder_{side}", f"elbow_{side}", f"wrist_{side}")
    if weight <= 0.0 or not all(n in joints for n in needed):
        return joints
    shoulder = joints[f"shoulder_{side}"]
    upper = float(np.linalg.norm(joints[f"elbow_{side}"] - shoulder))
    fore = float(np.linalg.norm(joints[f"wrist_{side}"] - joints[f"elbow_{side}"]))
    up = np.array([0.0, 0.0, 1.0])
    forward = np.array([np.cos(heading_rad), np.sin(heading_rad), 0.0])
    if g.gesture == "take":
        # The elbow at the side, a little out, the forearm level, forward and outward:
        # holding a tray. Its outline shows to a camera in front; a forearm raised
        # before the chest would hide in the torso.
        side_dir = np.cross(forward, up) * (1.0 if side == "right" else -1.0)
        upper_dir = -up * np.cos(0.35) + side_dir * np.sin(0.35)
        elbow = shoulder + upper_dir * upper
        out_dir = forward * np.cos(0.6) + side_dir * np.sin(0.6)
    else:
        out_dir = forward * np.cos(g.place_pitch_rad) - up * np.sin(g.place_pitch_rad)
        elbow = shoulder + out_dir * upper
    wrist = elbow + out_dir * fore
    target = {
        f"elbow_{side}": elbow,
        f"wrist_{side}": wrist,
        f"hand_{side}": wrist + out_dir * 0.07,
        f"hand_tip_{side}": wrist + out_dir * 0.15,
        f"thumb_{side}": wrist + out_dir * 0.05 + forward * 0.03,
    }
    posed = dict(joints)
    for name, p in target.items():
        if name in posed:
            posed[name] = posed[name] * (1 - weight) + p * weight
    return posed
