"""The safety supervisor's configuration (``configs/safety.toml``): frozen structs with
units in every field name, loaded and checked with file and field in every error.

The numbers are the cell's safety parameters; they live here and nowhere in code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import msgspec

from bus.configfile import StrictConfig, convert_config, read_toml
from bus.errors import ConfigError

__all__ = [
    "BrakingPoint",
    "FreshnessConfig",
    "HysteresisConfig",
    "PlausibilityConfig",
    "SafetyConfig",
    "SsmConfig",
    "ZonesConfig",
    "check_safety_config",
    "load_safety_config",
]

NonNeg = Annotated[float, msgspec.Meta(ge=0.0)]
Positive = Annotated[float, msgspec.Meta(gt=0.0)]
Fraction = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]


class SsmConfig(StrictConfig, frozen=True, kw_only=True):
    """Speed and separation monitoring parameters (ISO/TS 15066, 5.5.4).

    Attributes:
        reaction_time_source: How ``T_r`` is found. ``frame_age``: per decision, the
            held skeleton frame's age (sensing, tracking, transport: measured from its
            stamp) plus ``reaction_after_frame_s``; ``fixed``: ``reaction_time_s``
            always (it must cover the oldest frame accepted).
        reaction_time_s: ``T_r`` with ``reaction_time_source = "fixed"``: sensing,
            tracking, supervisor cycle and transport up to the stop command reaching
            the robot controller.
        reaction_after_frame_s: With ``frame_age``, the part of ``T_r`` after the
            frame's age: the supervisor's tick, the longest an override stays in
            force without a newer one (the robot's override deadline, if the
            supervisor stalls), transport, and the clocks' allowed offset
            (``freshness.max_future_s``).
        default_human_speed_m_s: Human speed toward the robot where it is not
            measured (ISO 13855 walking speed, 1.6 m/s). Above 0: 0 would take an
            unmeasured person as standing still.
        human_speed_source: ``tracked`` uses the skeleton velocities (the default
            where a joint has none); ``standard`` always uses the default.
        min_human_speed_m_s: Floor under a tracked human speed toward the robot.
        human_accel_m_s2: How fast a tracked body part may speed up toward the robot: a
            tracked speed is raised by this times the time from its frame to the
            robot's reaction (:meth:`speed_margin_m_s`), since the speed is as old as
            its frame (a hand reaching out speeds up ~5-10 m/s²; 0 trusts the tracked
            speed as is).
        min_joint_confidence: Joints below this confidence count as unmeasured
            (default speed, worst uncertainty).
        lost_person_confidence: A person whose every joint is below this confidence
            is lost (a tracker coasting on a prediction): their skeleton is a fault,
            as a stale one is, and the robot stops.
        intrusion_distance_m: ``C``: body parts that reach past what the tracker sees.
        uncertainty_sigmas: ``k`` in ``Z_d = k sqrt(u^T Sigma u)``.
        unknown_position_uncertainty_m: ``Z_d`` of a joint without a covariance.
        robot_position_uncertainty_m: ``Z_r``: encoder, model and calibration error of
            the robot's capsules.
        max_program_speed_fraction: Fastest fraction of each joint's velocity limit a
            program may command at override 1 (the driver enforces it).
        unattached_joint_radius_m: Radius of a sphere around a tracked joint that no
            body capsule covers (so every seen joint counts).
    """

    reaction_time_source: Literal["fixed", "frame_age"] = "fixed"
    reaction_time_s: NonNeg = 0.15
    reaction_after_frame_s: NonNeg = 0.13
    default_human_speed_m_s: Annotated[float, msgspec.Meta(gt=0.0)] = 1.6
    human_speed_source: Literal["tracked", "standard"] = "tracked"
    min_human_speed_m_s: NonNeg = 0.0
    human_accel_m_s2: NonNeg = 0.0
    min_joint_confidence: Fraction = 0.5
    lost_person_confidence: Fraction = 0.01
    intrusion_distance_m: NonNeg = 0.1
    uncertainty_sigmas: NonNeg = 3.0
    unknown_position_uncertainty_m: NonNeg = 0.1
    robot_position_uncertainty_m: NonNeg = 0.02
    max_program_speed_fraction: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 1.0
    unattached_joint_radius_m: NonNeg = 0.1

    def reaction_time_at(self, frame_age_s: float) -> float:
        """``T_r`` for a decision on a skeleton frame ``frame_age_s`` old, seconds."""
        if self.reaction_time_source == "frame_age":
            return max(frame_age_s, 0.0) + self.reaction_after_frame_s
        return self.reaction_time_s

    def speed_margin_m_s(self, frame_age_s: float) -> float:
        """What a tracked speed toward the robot is raised by, m/s: the acceleration
        over the time from the frame to the robot's reaction (``fixed``: the age plus
        ``T_r``, as ``T_r`` there is a constant; ``frame_age``: ``T_r``, which holds
        the age)."""
        t_r = self.reaction_time_at(frame_age_s)
        if self.reaction_time_source == "frame_age":
            return self.human_accel_m_s2 * t_r
        return self.human_accel_m_s2 * (max(frame_age_s, 0.0) + t_r)


class BrakingPoint(StrictConfig, frozen=True, kw_only=True):
    """One measured (or specified) stop of the robot, as ISO 10218-1 Annex B reports.

    Attributes:
        speed_fraction: Robot speed when the stop was commanded, as a fraction of
            the joint velocity limits (0.33, 0.66, 1.0 in the standard's tests).
        stopping_time_s: ``T_s``: from the stop command reaching the controller to
            standstill.
        stopping_distance_m: ``S_s``: the largest distance any point of the robot
            travelled during that stop.
    """

    speed_fraction: Fraction
    stopping_time_s: NonNeg
    stopping_distance_m: NonNeg


class ZonesConfig(StrictConfig, frozen=True, kw_only=True):
    """Distance zones: a protective stop distance (always active) and a slow band.

    Attributes:
        stop_distance_m: Separation at or below which the robot stops, in any mode.
        slow_distance_m: In ``zones`` mode, the robot runs at ``slow_scale`` below this.
        slow_scale: Override inside the slow band.
    """

    stop_distance_m: NonNeg = 0.05
    slow_distance_m: NonNeg = 1.0
    slow_scale: Fraction = 0.25


class HysteresisConfig(StrictConfig, frozen=True, kw_only=True):
    """How the override rises again (it falls at once).

    Attributes:
        resume_margin_m: The separation must exceed what a higher override needs by
            this much before the override rises.
        resume_hold_s: ... continuously for this long.
        max_rise_per_s: Fastest rise of the override (1/s); 0.5 = stop to full in 2 s.
        min_override: An SSM target below this is a protective stop: the robot is
            held at rest rather than left creeping. SSM lets a person come as close
            as they like to a robot at rest, while a creeping robot must keep
            ``S_p``, whose human terms alone nearly exceed the separation by then.
    """

    resume_margin_m: NonNeg = 0.05
    resume_hold_s: NonNeg = 0.5
    max_rise_per_s: Positive = 0.5
    min_override: Annotated[float, msgspec.Meta(ge=0.0, lt=1.0)] = 0.0


class FreshnessConfig(StrictConfig, frozen=True, kw_only=True):
    """Deadlines after which an input counts as missing (the robot stops).

    Attributes:
        skeletons_max_age_s: Oldest usable skeleton message (3 frames at 30 Hz).
        joint_state_max_age_s: Oldest usable joint state.
        max_future_s: A stamp this far ahead of the tick is invalid (clock error).
    """

    skeletons_max_age_s: Positive = 0.1
    joint_state_max_age_s: Positive = 0.05
    max_future_s: NonNeg = 0.01


def _default_braking() -> tuple[BrakingPoint, ...]:
    return (BrakingPoint(speed_fraction=1.0, stopping_time_s=0.5, stopping_distance_m=0.5),)


class PlausibilityConfig(StrictConfig, frozen=True, kw_only=True):
    """Which tracked joints are implausible (``safety.plausibility``).

    Attributes:
        enabled: Check the skeletons (off: every joint taken as reported).
        max_speed_m_s: The fastest a body part is taken to move: well above human
            motion in a cell (hands reach 2-3 m/s in fast manual work).
        jitter_m: The tracker's own frame-to-frame noise a joint may add on top of
            that motion (Kinect hands and feet: several cm).
        bone_tolerance: Relative change of a bone's length (against the track's
            running reference) beyond which its end that moved more is implausible.
        hold_s: How long an implausible joint is also taken where it was last
            plausible, and after which it is re-anchored where it is reported.
        forget_s: A track not seen for this long is a new appearance when it returns.
    """

    enabled: bool = True
    max_speed_m_s: Positive = 4.0
    jitter_m: NonNeg = 0.15
    bone_tolerance: NonNeg = 0.35
    hold_s: NonNeg = 0.5
    forget_s: Positive = 1.0


class SafetyConfig(StrictConfig, frozen=True, kw_only=True):
    """The whole safety configuration.

    Attributes:
        frame_id: Frame the skeletons must be in: the robot base frame.
        mode: ``ssm`` (the ISO/TS 15066 protective distance), ``zones`` (the slow
            band), or ``ssm+zones`` (the lower of the two).
        ssm: Speed and separation monitoring parameters.
        braking: The robot's stops at increasing speeds (at least one, the last at
            ``speed_fraction = 1``).
        zones: Stop distance and slow band.
        hysteresis: Resume rules.
        freshness: Input deadlines.
        plausibility: Which tracked joints are implausible, and for how long the
            supervisor also holds their last plausible place.
    """

    frame_id: str = "base"
    mode: Literal["ssm", "zones", "ssm+zones"] = "ssm"
    ssm: SsmConfig = SsmConfig()
    braking: tuple[BrakingPoint, ...] = msgspec.field(default_factory=_default_braking)
    zones: ZonesConfig = ZonesConfig()
    hysteresis: HysteresisConfig = HysteresisConfig()
    freshness: FreshnessConfig = FreshnessConfig()
    plausibility: PlausibilityConfig = PlausibilityConfig()


def check_safety_config(config: SafetyConfig, file: str = "<memory>") -> None:
    """Check the rules between fields that the types alone cannot express.

    Args:
        config: The configuration.
        file: File name for the error.

    Raises:
        ConfigError: The braking table is empty, not increasing in speed, does not
            end at speed fraction 1, has a stopping time or distance that falls with
            speed or a distance that is not convex in speed (linear interpolation is
            then not conservative); the reaction time is shorter than the oldest
            skeleton accepted; or the slow band is inside the stop distance.
    """
    pts = config.braking
    if not pts:
        raise ConfigError(file, "braking", "empty; give at least the stop at speed_fraction = 1")
    if pts[-1].speed_fraction != 1.0:
        raise ConfigError(
            file,
            f"braking[{len(pts) - 1}].speed_fraction",
            f"= {pts[-1].speed_fraction}; the last stop must be at full speed (1.0)",
        )
    prev_v, prev_t, prev_d, prev_slope = 0.0, pts[0].stopping_time_s, 0.0, 0.0
    for i, p in enumerate(pts):
        if i > 0 and p.speed_fraction <= prev_v:
            raise ConfigError(
                file,
                f"braking[{i}].speed_fraction",
                f"= {p.speed_fraction}, must be above the previous {prev_v}",
            )
        if p.stopping_time_s < prev_t:
            raise ConfigError(
                file,
                f"braking[{i}].stopping_time_s",
                f"= {p.stopping_time_s} < {prev_t} at a lower speed; stopping time "
                "must not fall with speed",
            )
        if p.speed_fraction == 0.0:
            if p.stopping_distance_m != 0.0:
                raise ConfigError(
                    file,
                    f"braking[{i}].stopping_distance_m",
                    "must be 0 at speed_fraction 0",
                )
        else:
            slope = (p.stopping_distance_m - prev_d) / (p.speed_fraction - prev_v)
            if slope < prev_slope * (1.0 - 1e-9):
                raise ConfigError(
                    file,
                    f"braking[{i}].stopping_distance_m",
                    f"= {p.stopping_distance_m} makes the distance concave in speed "
                    f"(slope {slope:.4g} m below the previous {prev_slope:.4g} m); "
                    "interpolation needs distances that grow at least linearly",
                )
            prev_slope = slope
        prev_v, prev_t, prev_d = p.speed_fraction, p.stopping_time_s, p.stopping_distance_m
    if (
        config.ssm.reaction_time_source == "fixed"
        and config.ssm.reaction_time_s < config.freshness.skeletons_max_age_s
    ):
        raise ConfigError(
            file,
            "ssm.reaction_time_s",
            f"= {config.ssm.reaction_time_s} s < freshness.skeletons_max_age_s = "
            f"{config.freshness.skeletons_max_age_s} s: a skeleton that old is accepted, so "
            "the reaction time must cover its age",
        )
    z = config.zones
    if z.slow_distance_m < z.stop_distance_m:
        raise ConfigError(
            file,
            "zones.slow_distance_m",
            f"= {z.slow_distance_m} < stop_distance_m = {z.stop_distance_m}",
        )


def load_safety_config(path: str | Path) -> SafetyConfig:
    """Load and check ``configs/safety.toml``.

    Args:
        path: The TOML file.

    Returns:
        The checked configuration.

    Raises:
        ConfigError: ``file:field: problem`` for a missing file, bad TOML or any bad field.
    """
    config = convert_config(read_toml(path), SafetyConfig, file=str(path))
    check_safety_config(config, str(path))
    return config
