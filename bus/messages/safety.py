"""Safety messages: the supervisor's speed override, with the pair and the protective
separation distance terms that limit it."""

from __future__ import annotations

from typing import ClassVar

import msgspec

from bus.messages.base import Message, NonNegInt, Unit

__all__ = ["LimitingPair", "ProtectiveTerms", "SpeedOverride"]


class LimitingPair(msgspec.Struct, frozen=True, kw_only=True):
    """The human capsule and robot link whose separation limits the override.

    Attributes:
        track_id: Track id of the person.
        human_capsule: Body capsule name (``torso``, ``hand_left``, ...).
        robot_link: Robot capsule name from the robot config (``forearm``, ...).
    """

    track_id: NonNegInt
    human_capsule: str
    robot_link: str


class ProtectiveTerms(msgspec.Struct, frozen=True, kw_only=True):
    """The terms of the protective separation distance
    ``S_p = S_h + S_r + S_s + C + Z_d + Z_r`` (ISO/TS 15066, 5.5.4) for one pair, at the
    published override.

    Attributes:
        s_h_m: Human contribution ``v_h (T_r + T_s)``, metres.
        s_r_m: Robot contribution during the reaction time ``v_r T_r``, metres.
        s_s_m: Robot stopping distance, metres.
        c_m: Intrusion distance, metres.
        z_d_m: Human position uncertainty along the separation direction, metres.
        z_r_m: Robot position uncertainty, metres.
        v_h_m_s: Human speed toward the robot used in ``S_h``, m/s.
        v_r_m_s: Robot speed toward the human used in ``S_r``, m/s.
        t_r_s: Reaction time ``T_r``, seconds.
        t_s_s: Stopping time ``T_s``, seconds.
    """

    s_h_m: float
    s_r_m: float
    s_s_m: float
    c_m: float
    z_d_m: float
    z_r_m: float
    v_h_m_s: float
    v_r_m_s: float
    t_r_s: float
    t_s_s: float

    @property
    def total_m(self) -> float:
        """``S_p``, metres."""
        return self.s_h_m + self.s_r_m + self.s_s_m + self.c_m + self.z_d_m + self.z_r_m


class SpeedOverride(Message, frozen=True, kw_only=True):
    """The speed the robot may move at, published by the safety supervisor.

    Attributes:
        scale: Allowed fraction of programmed speed, in [0, 1].
        stop: Protective stop requested (``scale`` is then 0).
        seq: Counter; a driver that sees no new value within its deadline stops.
        reason: Why this value (the limiting pair, a stale input, ...).
        separation_m: Current minimum human-robot separation, if known.
        protective_distance_m: The protective separation distance S_p of the
            limiting pair at ``scale``, if computed.
        limiting_pair: The person, body capsule and robot link that limit ``scale``
            (``None`` with nobody in the cell or on a fault).
        terms: The S_p terms of the limiting pair at ``scale`` (``None`` as above).
        skeletons_stamp_ns: Stamp of the skeletons this decision used: with several
            sources (cameras), the oldest of each source's newest message, so a
            decision reaches a frame instant only once every camera's skeletons of it
            are in (input age and end-to-end latency are measured from it).
        joint_state_stamp_ns: Stamp of the newest joint state it used.
        motion_bound_stamp_ns: Stamp of the robot's planned motion
            (``robot/motion_bound``) that bounded the robot's speed; ``None``: every
            joint at its limit was assumed. The software robot starts a move only
            under an override that knew of it.
    """

    SCHEMA: ClassVar[str] = "hricell.SpeedOverride"

    scale: Unit
    stop: bool
    seq: NonNegInt
    reason: str = ""
    separation_m: float | None = None
    protective_distance_m: float | None = None
    limiting_pair: LimitingPair | None = None
    terms: ProtectiveTerms | None = None
    skeletons_stamp_ns: NonNegInt | None = None
    joint_state_stamp_ns: NonNegInt | None = None
    motion_bound_stamp_ns: NonNegInt | None = None

    def __post_init__(self) -> None:
        if self.stop and self.scale != 0.0:
            raise ValueError(f"scale = {self.scale} with stop = true; a stop has scale 0")
