"""The safety core: skeletons, joint states and ticks in, speed overrides out.

Pure: time comes from the tick (``step(now_ns)``) and the message stamps, never from
the wall clock; no I/O. The bus node feeds it and publishes what it returns.

Fail closed: the override is a protective stop, within the same ``step``, when an
input is missing (none received yet), stale (older than its deadline at the tick),
stamped in the future, invalid (NaN, wrong frame, wrong joints, outside the joint
limits) or when tick time runs backwards. A message older than the one held is
ignored, so a late message cannot refresh a stale stream. Skeletons are held per
source (one tracker per camera, ``safety.skeleton_sources``), each checked on its
own. The override published is never above what the freshest valid inputs allow
(the limiter only lowers it).
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.messages.human import Skeletons
from bus.messages.robot import JointState, MotionBound
from bus.messages.safety import LimitingPair, ProtectiveTerms, SpeedOverride
from kinematics.arm_geometry import ArmGeometry, PlacedArm
from kinematics.robot_config import JOINT_LIMIT_TOLERANCE_RAD, RobotConfig
from safety.braking import BrakingTable
from safety.config import SafetyConfig, check_safety_config
from safety.errors import SafetyInputError
from safety.hysteresis import OverrideLimiter
from safety.pair_kernel import P_PROGRAM_SPEED, P_REACTION_S, P_SPEED_MARGIN
from safety.pairs import ArmMotion, PairParams, PairsResult, evaluate_pairs
from safety.plausibility import SkeletonPlausibility
from safety.separation import protective_terms
from safety.skeleton_sources import SkeletonSources
from safety.zones import zone_override

__all__ = ["JOINT_LIMIT_TOLERANCE_RAD", "SafetyCore", "SafetyStatus"]

Array = NDArray[np.float64]


class _Robot(msgspec.Struct, frozen=True):
    stamp_ns: int
    q_rad: Array
    qd_rad_s: Array | None
    speed_fraction: float


class SafetyStatus(msgspec.Struct, frozen=True):
    """What the last ``step`` saw, beyond the published override (for tools and tests).

    Attributes:
        faults: Why the inputs were unusable (empty if they were fine).
        target: Override the inputs allowed before the limiter, in [0, 1].
        pairs: The all-pairs result, or None (fault, or nobody tracked).
    """

    faults: tuple[str, ...]
    target: float
    pairs: PairsResult | None


class SafetyCore:
    """Speed and separation monitoring for one arm and any number of tracked people.

    Args:
        config: The safety configuration (checked again here).
        robot: The robot description (DH table, limits, capsules).
        skeleton_sources: Skeleton sources (``Skeletons.source``, one tracker per
            camera) that must all have sent, and stay fresh, before the robot moves;
            any other source is held, and must stay fresh, once it has sent.

    Raises:
        ConfigError: ``config`` breaks a rule between its fields.
        ValueError: A skeleton source is listed twice.
    """

    def __init__(
        self, config: SafetyConfig, robot: RobotConfig, skeleton_sources: tuple[str, ...] = ()
    ) -> None:
        check_safety_config(config)
        self.config = config
        self.arm = ArmGeometry(robot)
        self.braking = BrakingTable.from_points(config.braking)
        self.limiter = OverrideLimiter(config.hysteresis)
        # One flat vector, its speed margin updated in place each tick.
        self._params = PairParams.from_config(config).as_array()
        self._lower = robot.lower() - JOINT_LIMIT_TOLERANCE_RAD
        self._upper = robot.upper() + JOINT_LIMIT_TOLERANCE_RAD
        self._order: dict[tuple[str, ...], tuple[int, ...]] = {}
        self._lower_l = self._lower.tolist()
        self._upper_l = self._upper.tolist()
        self._vmax_l = self.arm.velocity_limits_rad_s.tolist()
        self.skeletons = SkeletonSources(config, skeleton_sources)
        self._robot: _Robot | None = None
        self._robot_stamp_ns: int | None = None
        self._robot_fault = ""
        self._plausibility: dict[str, SkeletonPlausibility] = {}
        self._bound: tuple[int, Array] | None = None
        self._bound_used_ns: int | None = None
        #: Motion bounds refused (malformed); the limits were used instead.
        self.motion_bound_refused = 0
        self._placed: tuple[int, PlacedArm] | None = None
        self._last_tick_ns: int | None = None
        self._seq = 0
        self.status = SafetyStatus(faults=("not started",), target=0.0, pairs=None)

    # --- inputs -------------------------------------------------------------------------
    def on_skeletons(self, msg: Skeletons) -> None:
        """Take a skeleton message (ignored if older than the one held from its source).

        Args:
            msg: Tracked people; must be in ``config.frame_id``.
        """
        if self.config.plausibility.enabled:
            check = self._plausibility.get(msg.source)
            if check is None:
                check = self._plausibility[msg.source] = SkeletonPlausibility(
                    self.config.plausibility
                )
            held = self.skeletons.held_stamp_ns(msg.source)
            if held is not None and msg.stamp_ns < held:
                return  # older than the one held: the source's check sees time in order
            msg = check.step(msg).msg
        self.skeletons.take(msg)

    @property
    def implausible_counts(self) -> dict[str, int]:
        """Skeleton frames with an implausible joint, and implausible joints, so far
        (every source)."""
        checks = self._plausibility.values()
        return {
            "implausible_skeleton_frames": sum(c.implausible_frames for c in checks),
            "implausible_skeleton_joints": sum(c.implausible_joints for c in checks),
        }

    def on_joint_state(self, msg: JointState) -> None:
        """Take a joint state (ignored if older than the one held).

        Args:
            msg: Measured joints; names must be the robot's joints (any order);
                positions in rad, velocities in rad/s (empty = unknown: the worst
                speed is assumed).
        """
        if self._robot_stamp_ns is not None and msg.stamp_ns < self._robot_stamp_ns:
            return
        self._robot_stamp_ns = msg.stamp_ns
        try:
            self._robot = self._read_joint_state(msg)
            self._robot_fault = ""
        except SafetyInputError as exc:
            self._robot = None
            self._robot_fault = str(exc)

    def _read_joint_state(self, msg: JointState) -> _Robot:
        order = self._joint_order(msg.names)
        if order is None:
            raise SafetyInputError(
                "joint_state", f"joints {list(msg.names)}, expected {list(self.arm.joint_names)}"
            )
        pos = msg.position_rad
        # Plain-Python loops: for six joints faster than numpy, and NaN fails them too.
        q_l = [pos[k] for k in order]
        for v, lo, hi in zip(q_l, self._lower_l, self._upper_l, strict=True):
            if not lo <= v <= hi:
                raise SafetyInputError(
                    "joint_state",
                    f"position_rad {list(pos)} non-finite or outside the joint limits",
                )
        q = np.array(q_l)
        qd: Array | None = None
        phi = self.config.ssm.max_program_speed_fraction
        vel = msg.velocity_rad_s
        if vel:
            if len(vel) != len(order):
                raise SafetyInputError("joint_state", f"bad velocity_rad_s {list(vel)}")
            qd_l = [vel[k] for k in order]
            phi = 0.0
            for v, vm in zip(qd_l, self._vmax_l, strict=True):
                if not math.isfinite(v):
                    raise SafetyInputError("joint_state", f"bad velocity_rad_s {list(vel)}")
                phi = max(phi, abs(v) / vm)
            qd = np.array(qd_l)
        return _Robot(msg.stamp_ns, q, qd, phi)

    def on_motion_bound(self, stamp_ns: int, bound_rad_s: Array) -> None:
        """Take the robot's planned motion: the fastest each joint will move at
        override 1 over its current and next move, rad/s (the robot service knows
        them). While it is fresh (``freshness.joint_state_max_age_s``) it bounds the
        robot's speed toward a person instead of every joint at its limit; a bound
        that is not one per joint, not finite or negative is refused (the limits are
        used) and counted, and no bound ever allows more than the limits do."""
        b = np.asarray(bound_rad_s, dtype=float)
        if b.shape != self.arm.velocity_limits_rad_s.shape or not np.all(np.isfinite(b) & (b >= 0)):
            self.motion_bound_refused += 1
            self._bound = None
            return
        if self._bound is None or stamp_ns >= self._bound[0]:
            self._bound = (stamp_ns, b)

    def _joint_order(self, names: tuple[str, ...]) -> tuple[int, ...] | None:
        """Where each of the arm's joints is in a message naming ``names`` (None: not
        exactly the arm's joints), cached per name tuple."""
        order = self._order.get(names)
        if order is None:
            arm = self.arm.joint_names
            if sorted(names) != sorted(arm) or len(set(names)) != len(names):
                return None
            order = self._order[names] = tuple(names.index(n) for n in arm)
        return order

    def on_motion_bound_message(self, msg: MotionBound) -> None:
        """Take ``robot/motion_bound`` (:meth:`on_motion_bound`), its joints by name;
        one whose names are not the arm's joints is refused and counted."""
        order = self._joint_order(msg.names)
        if order is None:
            self.motion_bound_refused += 1
            self._bound = None
            return
        bound = msg.velocity_bound_rad_s
        self.on_motion_bound(msg.stamp_ns, np.array([bound[k] for k in order]))

    def _speed_bound(self, now_ns: int) -> tuple[Array, float, int | None]:
        """Per-joint speeds at override 1, the program fraction for ``v_ref`` and the
        planned motion's stamp: the planned motion's while fresh, else every joint's
        limit times the programs' ``max_program_speed_fraction`` (stamp None)."""
        limits = self.arm.velocity_limits_rad_s
        f = self.config.ssm.max_program_speed_fraction
        if self._bound is not None:
            age_s = (now_ns - self._bound[0]) / 1e9
            if (
                -self.config.freshness.max_future_s
                <= age_s
                <= (self.config.freshness.joint_state_max_age_s)
            ):
                return np.minimum(self._bound[1], limits * f), 1.0, self._bound[0]
        return limits, f, None

    # --- the cycle ----------------------------------------------------------------------
    def step(
        self,
        now_ns: int,
        *,
        skeletons: Skeletons | None = None,
        joint_state: JointState | None = None,
        motion_bound: tuple[int, Array] | None = None,
    ) -> SpeedOverride:
        """One supervisor cycle at tick time ``now_ns``.

        Args:
            now_ns: Tick time, nanoseconds, in the same clock as the message stamps.
            skeletons: A skeleton message that arrived since the last step, if any.
            joint_state: A joint state that arrived since the last step, if any.
            motion_bound: ``(stamp_ns, per-joint speed bound at override 1, rad/s)``
                of the robot's planned motion, if one arrived (:meth:`on_motion_bound`).

        Returns:
            The override to publish (``seq`` counts up from 1).
        """
        if skeletons is not None:
            self.on_skeletons(skeletons)
        if joint_state is not None:
            self.on_joint_state(joint_state)
        if motion_bound is not None:
            self.on_motion_bound(*motion_bound)
        faults = self._faults(now_ns)
        self._last_tick_ns = (
            now_ns if self._last_tick_ns is None else max(now_ns, self._last_tick_ns)
        )
        self._seq += 1
        if faults:
            self.limiter.update(now_ns, 0.0, 0.0, stop=True)
            self.status = SafetyStatus(faults=faults, target=0.0, pairs=None)
            return SpeedOverride(
                stamp_ns=now_ns,
                frame_id=self.config.frame_id,
                scale=0.0,
                stop=True,
                seq=self._seq,
                reason="protective stop: " + "; ".join(faults),
                skeletons_stamp_ns=self.skeletons.stamp_ns,
                joint_state_stamp_ns=self._robot_stamp_ns,
            )
        return self._evaluate(now_ns)

    def _faults(self, now_ns: int) -> tuple[str, ...]:
        fr = self.config.freshness
        faults: list[str] = []
        if self._last_tick_ns is not None and now_ns < self._last_tick_ns:
            faults.append(f"tick time {now_ns} ns went back from {self._last_tick_ns} ns")
        faults += self.skeletons.faults(now_ns)
        stamp, max_age = self._robot_stamp_ns, fr.joint_state_max_age_s
        if stamp is None:
            faults.append("no joint_state yet")
        else:
            if self._robot_fault:
                faults.append(self._robot_fault)
            age_s = (now_ns - stamp) / 1e9
            if age_s > max_age:
                faults.append(f"joint_state stale: {age_s:.3f} s old > {max_age} s")
            elif -age_s > fr.max_future_s:
                faults.append(f"joint_state stamped {-age_s:.3f} s ahead of the tick")
        return tuple(faults)

    def _placed_arm(self, robot: _Robot) -> PlacedArm:
        if self._placed is None or self._placed[0] != robot.stamp_ns:
            self._placed = (robot.stamp_ns, self.arm.place(robot.q_rad))
        return self._placed[1]

    def _evaluate(self, now_ns: int) -> SpeedOverride:
        robot = self._robot
        assert robot is not None  # no faults
        body, body_sources = self.skeletons.body()
        cfg = self.config
        margin = cfg.hysteresis.resume_margin_m
        oldest = self.skeletons.stamp_ns
        t_r = cfg.ssm.reaction_time_at(0.0)
        if oldest is not None:
            # The oldest source's age: every tracked person is taken as that stale.
            age_s = max(now_ns - oldest, 0) / 1e9
            t_r = cfg.ssm.reaction_time_at(age_s)
            self._params[P_REACTION_S] = t_r
            self._params[P_SPEED_MARGIN] = cfg.ssm.speed_margin_m_s(age_s)
        if len(body) == 0:
            self._bound_used_ns = None  # nobody to keep a distance from: any speed
            value = self.limiter.update(now_ns, 1.0, 1.0, stop=False)
            self.status = SafetyStatus(faults=(), target=1.0, pairs=None)
            return self._publish(now_ns, value, "nobody tracked", None, None, None)
        arm = self._placed_arm(robot)
        bound, fraction, self._bound_used_ns = self._speed_bound(now_ns)
        self._params[P_PROGRAM_SPEED] = fraction
        motion = ArmMotion(bound, robot.qd_rad_s, robot.speed_fraction)
        res = evaluate_pairs(arm, motion, body, self._params, self.braking)
        sep = res.min_separation_m
        stop_reason = ""
        if not sep > cfg.zones.stop_distance_m:
            stop_reason = f"separation {sep:.3f} m <= stop distance {cfg.zones.stop_distance_m} m"
        target, resume = 1.0, 1.0
        if cfg.mode != "zones":
            if res.override < 0.0 and not stop_reason:
                stop_reason = "separation below S_p even at the slowest attainable speed"
            target = max(res.override, 0.0)
            resume = max(res.override_with_margin, 0.0)
            if target < cfg.hysteresis.min_override and not stop_reason:
                # a creeping robot still owes S_p; one at rest may be touched
                stop_reason = (
                    f"override {target:.3f} below min_override {cfg.hysteresis.min_override}"
                )
        if cfg.mode != "ssm":
            target = min(target, zone_override(sep, cfg.zones))
            resume = min(resume, zone_override(sep - margin, cfg.zones))
        stop = bool(stop_reason)
        if stop:
            target = 0.0
        value = self.limiter.update(now_ns, target, min(resume, target), stop=stop)
        self.status = SafetyStatus(faults=(), target=target, pairs=res)
        i, j = res.limiting
        pair = LimitingPair(
            track_id=body.track_ids[j],
            human_capsule=body.names[j],
            robot_link=self.arm.names[i],
        )
        terms = protective_terms(
            value,
            human_speed_m_s=res.human_speed_m_s,
            human_uncertainty_m=res.human_uncertainty_m,
            robot_reference_speed_m_s=res.robot_reference_speed_m_s,
            robot_measured_speed_m_s=res.robot_measured_speed_m_s,
            robot_measured_speed_bound_m_s=res.robot_measured_speed_bound_m_s,
            measured_speed_fraction=robot.speed_fraction,
            ssm=cfg.ssm
            if (t_r, fraction) == (cfg.ssm.reaction_time_s, cfg.ssm.max_program_speed_fraction)
            else msgspec.structs.replace(
                cfg.ssm, reaction_time_s=t_r, max_program_speed_fraction=fraction
            ),
            braking=self.braking,
        )
        if stop:
            reason = f"protective stop: {stop_reason}"
        elif self.limiter.stopped:
            reason = "stopped: waiting for the separation to clear"
        else:
            # Track ids are each tracker's own: name the tracker when there are several.
            seen_by = f" ({body_sources[j]})" if len(self.skeletons.sources) > 1 else ""
            reason = (
                f"track {pair.track_id}{seen_by} {pair.human_capsule} vs {pair.robot_link}: "
                f"separation {res.limiting_separation_m:.3f} m, S_p {terms.total_m:.3f} m"
            )
        return self._publish(now_ns, value, reason, sep, pair, terms)

    def _publish(
        self,
        now_ns: int,
        value: float,
        reason: str,
        separation_m: float | None,
        pair: LimitingPair | None,
        terms: ProtectiveTerms | None,
    ) -> SpeedOverride:
        stopped = self.limiter.stopped and value == 0.0
        return SpeedOverride(
            stamp_ns=now_ns,
            frame_id=self.config.frame_id,
            scale=0.0 if stopped else min(max(value, 0.0), 1.0),
            stop=stopped,
            seq=self._seq,
            reason=reason,
            separation_m=separation_m
            if separation_m is None or math.isfinite(separation_m)
            else None,
            protective_distance_m=None if terms is None else terms.total_m,
            limiting_pair=pair,
            terms=terms,
            skeletons_stamp_ns=self.skeletons.stamp_ns,
            joint_state_stamp_ns=self._robot_stamp_ns,
            motion_bound_stamp_ns=self._bound_used_ns,
        )
