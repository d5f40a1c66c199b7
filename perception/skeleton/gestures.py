"""Take and place gestures ([HRI-3D] section 5), from a person's arm joints.

"The act of creating a virtual object is performed by placing the arm and forearm
in an angle of 90 degrees ... the gesture for placing the piece ... consists on
stretching out the arm." Per arm, the elbow angle is the angle between the upper
arm (shoulder -> elbow) and the forearm (elbow -> wrist): 90 deg for *take*, near 0
(straight) for *place*. A straight arm hanging at the side is not stretched out:
*place* also needs the upper arm raised ``place_min_elevation_deg`` from hanging.
A walking arm swings nearly straight and low, and bends far less than 90 deg.

Each gesture is a two-threshold state (enter inside ``*_tol``, leave outside it plus
``hysteresis_deg``) that must hold for ``hold_s`` before its event fires, once; it
fires again only after the pose has been left for ``rearm_s`` (debounce). The hand
(relative to the shoulder) must stay within ``hold_radius_m`` of where the hold
began: an arm sweeping through the pose on its way elsewhere (lowering from above
the head with the elbow bent, say) restarts the clock. *Take* also needs the upper
arm no higher than ``take_max_upper_elevation_deg`` (about horizontal): above it the
arms are lifting overhead. Joints below ``min_confidence`` stop the clock; a gap
between frames longer than ``max_gap_s`` starts afresh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import msgspec
import numpy as np
from numpy.typing import NDArray

__all__ = ["ArmGestures", "GestureDetector", "GestureEventData", "GestureSettings", "elbow_angles"]

Array = NDArray[np.float64]


class GestureSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<name>.gestures]``.

    Attributes:
        take_angle_deg: Elbow angle of *take* (upper arm vs forearm).
        take_tol_deg: How far from it still counts.
        take_min_elevation_deg: The forearm must be raised this far from hanging.
        take_max_upper_elevation_deg: The upper arm may be raised at most this far from
            hanging (90: horizontal). Above it the arm is lifting overhead, not taking.
        place_max_bend_deg: Largest elbow bend of a stretched arm.
        place_min_elevation_deg: Smallest upper-arm elevation from hanging for *place*.
        hysteresis_deg: Added to the tolerances to leave a pose.
        hold_s: Time a pose must hold before its event.
        hold_radius_m: The hand (relative to the shoulder) must stay this close to where
            the hold started: a held pose, not one the arm sweeps through.
        rearm_s: Time out of the pose before it can fire again.
        min_confidence: Arm joints less confident than this do not count.
        max_gap_s: Frames further apart than this start both arms afresh (a pose
            cannot be taken as held, or as never left, across a gap).
    """

    take_angle_deg: float = 90.0
    take_tol_deg: float = 22.0
    take_min_elevation_deg: float = 45.0
    take_max_upper_elevation_deg: float = 100.0
    place_max_bend_deg: float = 30.0
    place_min_elevation_deg: float = 60.0
    hysteresis_deg: float = 10.0
    hold_s: float = 0.4
    hold_radius_m: float = 0.2
    rearm_s: float = 0.3
    min_confidence: float = 0.3
    max_gap_s: float = 0.5


@dataclass(frozen=True)
class GestureEventData:
    """A gesture event: who, which, which hand, where the hand is (base frame)."""

    stamp_ns: int
    track_id: int
    gesture: str
    hand: str
    position_m: tuple[float, float, float]
    elbow_angle_deg: float


def _angle(a: list[float], b: list[float]) -> float:
    # Plain floats: numpy's per-call cost on 3-vectors was most of a gesture step.
    dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    c = dot / (
        math.sqrt(a[0] ** 2 + a[1] ** 2 + a[2] ** 2) * math.sqrt(b[0] ** 2 + b[1] ** 2 + b[2] ** 2)
        + 1e-12
    )
    return math.degrees(math.acos(min(max(c, -1.0), 1.0)))


def elbow_angles(
    shoulder: Array, elbow: Array, wrist: Array, up: Array
) -> tuple[float, float, float]:
    """(elbow bend, upper-arm elevation, forearm elevation) in degrees; elevation is the
    angle from hanging straight down."""
    sh, el, wr, u = (np.asarray(v, dtype=float).tolist() for v in (shoulder, elbow, wrist, up))
    upper = [el[i] - sh[i] for i in range(3)]
    fore = [wr[i] - el[i] for i in range(3)]
    down = [-u[i] for i in range(3)]
    return _angle(upper, fore), _angle(upper, down), _angle(fore, down)


@dataclass
class _PoseClock:
    inside: bool = False
    since_ns: int = 0
    fired: bool = False
    left_ns: int | None = None
    anchor: Array | None = None

    def step(
        self,
        enter: bool,
        stay: bool,
        stamp_ns: int,
        hold_ns: int,
        rearm_ns: int,
        hand: Array | None = None,
        radius_m: float = float("inf"),
    ) -> bool:
        """Advance; True when the event fires. ``hand`` (relative to the shoulder) must
        stay within ``radius_m`` of where the hold started: a pose swept through on the
        way somewhere else restarts its clock."""
        now_in = stay if self.inside else enter
        if now_in and not self.inside:
            self.since_ns, self.anchor = stamp_ns, hand
        if not now_in and self.inside:
            self.left_ns = stamp_ns
        self.inside = now_in
        if not now_in:
            if self.fired and self.left_ns is not None and stamp_ns - self.left_ns >= rearm_ns:
                self.fired = False
            return False
        if (
            hand is not None
            and self.anchor is not None
            and float(np.linalg.norm(hand - self.anchor)) > radius_m
        ):
            self.since_ns, self.anchor = stamp_ns, hand
        if not self.fired and stamp_ns - self.since_ns >= hold_ns:
            self.fired = True
            return True
        return False


@dataclass
class ArmGestures:
    """The take and place clocks of one arm."""

    take: _PoseClock = field(default_factory=_PoseClock)
    place: _PoseClock = field(default_factory=_PoseClock)


class GestureDetector:
    """Take/place detection for one person."""

    def __init__(self, settings: GestureSettings, up: Array | None = None) -> None:
        self.s = settings
        self.up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=float)
        self.arms = {"left": ArmGestures(), "right": ArmGestures()}
        self.last_ns: int | None = None

    def step(
        self,
        stamp_ns: int,
        track_id: int,
        joints: dict[str, Array],
        confidence: dict[str, float] | None = None,
    ) -> list[GestureEventData]:
        """Events fired by this frame's joints (name -> position (3,), base frame)."""
        s = self.s
        out: list[GestureEventData] = []
        hold, rearm = int(s.hold_s * 1e9), int(s.rearm_s * 1e9)
        if self.last_ns is not None and stamp_ns - self.last_ns > s.max_gap_s * 1e9:
            # Unseen for a while: nothing is known to have been held, or left.
            self.arms = {"left": ArmGestures(), "right": ArmGestures()}
        self.last_ns = stamp_ns
        for side, arm in self.arms.items():
            names = (f"shoulder_{side}", f"elbow_{side}", f"wrist_{side}")
            hand = joints.get(f"hand_{side}", joints.get(f"wrist_{side}"))
            ok = all(n in joints for n in names) and hand is not None
            if ok and confidence is not None:
                ok = all(confidence.get(n, 0.0) >= s.min_confidence for n in names)
            if not ok or hand is None:
                arm.take.step(False, False, stamp_ns, hold, rearm)
                arm.place.step(False, False, stamp_ns, hold, rearm)
                continue
            sh, el, wr = (joints[n] for n in names)
            bend, elev, fore_elev = elbow_angles(sh, el, wr, self.up)
            dev = abs(bend - s.take_angle_deg)
            take_in = (
                dev <= s.take_tol_deg
                and fore_elev >= s.take_min_elevation_deg
                and elev <= s.take_max_upper_elevation_deg
            )
            take_stay = (
                dev <= s.take_tol_deg + s.hysteresis_deg
                and fore_elev >= s.take_min_elevation_deg - s.hysteresis_deg
                and elev <= s.take_max_upper_elevation_deg + s.hysteresis_deg
            )
            place_in = bend <= s.place_max_bend_deg and elev >= s.place_min_elevation_deg
            place_stay = (
                bend <= s.place_max_bend_deg + s.hysteresis_deg
                and elev >= s.place_min_elevation_deg - s.hysteresis_deg
            )
            for gesture, clock, enter, stay in (
                ("take", arm.take, take_in, take_stay),
                ("place", arm.place, place_in, place_stay),
            ):
                if clock.step(enter, stay, stamp_ns, hold, rearm, hand - sh, s.hold_radius_m):
                    p = tuple(float(v) for v in hand)
                    out.append(
                        GestureEventData(stamp_ns, track_id, gesture, side, p, bend)  # type: ignore[arg-type]
                    )
        return out
