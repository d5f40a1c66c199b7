"""The safety-rule test: a skeleton stream replayed against the simulated robot's
pick-and-place cycle under the safety core's override, and the figures of the run.

No bus and no wall clock: time is the stream's stamps. Each supervisor cycle ``k`` at
``t_k = k / rate_hz`` (from the first skeleton message):

1. the simulator (:class:`sim.engine.CellSim`, its pick-and-place cycle, no cameras)
   advances its controller to ``t_k`` under the override set at the previous cycle,
   and reports the joint state (measured angles and commanded velocities);
2. the newest skeleton message that has arrived by ``t_k`` (stamp plus ``latency_s``)
   and that joint state go into :meth:`safety.SafetyCore.step`;
3. the check (below) compares the robot's actual motion with the person's true pose
   at ``t_k``;
4. the override goes to the controller (``set_override``).

The check, independent of what the supervisor saw: the true pose is the stream
interpolated to ``t_k`` (:meth:`SkeletonStream.truth_at`; the supervisor holds the
newest frame, up to a frame period older), the robot is at its true link angles with
its actual joint velocities. For every pair of a body capsule and a robot capsule,
``S`` is their surface distance and ``S_p`` the protective separation distance at the
robot's *actual* motion: the core's closed form at override 0 (``v_r`` = the measured
speed toward the person, ``v_s`` and ``phi`` the measured ones; nothing slower is
reachable before the robot reacts), with the person's tracked speed and the same
parameters as the supervisor, except that ``T_r`` is reduced by the age of the
skeleton frame the supervisor holds (``T_r`` runs from that frame's sensing: the
supervisor's ``S_p`` already paid for the person's motion since then, which the
interpolated truth shows; a person moving faster than their tracked speed over that
age shows up as a violation). The robot *moves* when a joint velocity exceeds
``MOVING_RAD_S``. A *stop is in force* from the cycle the published override is 0
(with or without the stop flag) until it is above 0 again; the robot may then brake
for the braking table's stopping time ``T_s`` at the speed fraction it had when the
stop was published (plus one cycle for the step that applies it).

- ``min_separation_m``: the smallest ``S`` over every cycle and pair.
- ``min_margin_m``: the smallest ``S - S_p`` over every pair and every cycle in which
  the robot moves with no stop in force, found exactly: inflating every body capsule
  by ``m`` lowers every pair's ``S`` by ``m`` and keeps its closest points and
  direction, so ``S - S_p >= m`` for every pair exactly when the core's all-pairs
  pass on the inflated capsules needs no stop; bisection on ``m``.
- ``violations``: cycles in which the robot moves and either (a) no stop is in force
  and some pair has ``S < S_p`` (the supervisor lets the robot run faster than any
  override could still allow at that separation), or (b) a stop is in force and the
  robot still moves after its stopping time (it brakes slower than the braking model
  ``S_p`` relies on). With no violation, ``min_margin_m >= 0``.
- ``braking_below_sp_s``: time the robot brakes under a stop in force while some pair
  has ``S < S_p``. Not a violation: SSM stops the robot exactly when ``S`` reaches
  ``S_p``, whose ``S_h = v_h (T_r + T_s)`` term is the approach it allows while the
  stop takes effect.
- ``time_stopped_s``: time the published override is 0 (a stop, including fail-closed
  stops for stale input and the start, until the limiter has held the resume margin).
- ``time_slowed_s``: time it is in (0, 1).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.messages import JointState, Person, Skeletons
from safety import (
    SafetyConfig,
    SafetyCore,
)
from safety.plausibility import GHOST_TRACK_OFFSET, SkeletonPlausibility
from sim.controller import ControllerSettings
from sim.engine import CellSim
from sim.scene import SimSettings
from tools.safety_check.checker import Checker
from tools.safety_check.streams import SkeletonStream

__all__ = ["MOVING_RAD_S", "CheckResult", "CheckSettings", "Checker", "run_check"]

Array = NDArray[np.float64]

#: A joint faster than this (rad/s) means the robot moves.
MOVING_RAD_S = 1e-6

#: A new track this far (m, mean joint position) from everybody the supervisor holds
#: is a person appearing, not one it could have followed.
APPEARANCE_M = 0.5


@dataclass(frozen=True)
class CheckSettings:
    """How the replay runs.

    Attributes:
        rate_hz: Supervisor (and controller) cycle rate.
        latency_s: Skeleton messages arrive this long after their stamp.
        max_seconds: Replay at most this long (None: the whole stream).
        controller: The simulated controller's settings (``require_override`` on:
            without a fresh override it does not move).
        strict: Judge every cycle on the recording as it is: no plausibility check of
            the truth, every violation counted in ``violations``.
        planned_motion: The supervisor bounds the robot's speed by its planned
            motion (the simulator's current and next move) instead of every joint at
            its limit.
    """

    rate_hz: float = 100.0
    latency_s: float = 0.0
    max_seconds: float | None = None
    controller: ControllerSettings = field(default_factory=ControllerSettings)
    strict: bool = False
    planned_motion: bool = True


@dataclass(frozen=True)
class CheckResult:
    """The figures of one replay (see the module docstring).

    Attributes:
        name: Recording name.
        path: Its file.
        layout: ``mcap``, ``kinect_v1_msrc12``, ``kinect_v2_reader``.
        duration_s: Replayed time.
        cycles: Supervisor cycles run.
        min_separation_m: Smallest true separation (None: nobody was ever tracked).
        min_margin_m: Smallest ``S - S_p`` while the robot moved with no stop in
            force, over the cycles the check judges (None: it never did with a person
            present).
        min_margin_at_s: When that was, seconds from the start.
        time_stopped_s: Time the override was 0.
        time_slowed_s: Time it was in (0, 1).
        violations: Cycles with the robot moving too fast (module docstring) whose
            truth is plausible motion.
        violations_at_implausible: Such cycles whose truth jumped (a frame around the
            cycle has an implausible joint, or a person appeared whom the supervisor
            has not received yet): the check cannot judge them.
        implausible_frames: Frames with an implausible joint (``safety.plausibility``).
        stops: Protective stops published (rising edges of ``stop``, not the start).
        braking_below_sp_s: Time braking under a stop with ``S < S_p`` for some pair.
        moves_done: Cycle moves the robot finished.
        moves_done_alone: ... in the same replay with nobody in the cell.
        person_distance_m: Mean spine-base distance from the robot base.
        skipped: Malformed rows or messages skipped.
        placement: How the person was placed.
    """

    name: str
    path: str
    layout: str
    duration_s: float
    cycles: int
    min_separation_m: float | None
    min_margin_m: float | None
    min_margin_at_s: float | None
    time_stopped_s: float
    time_slowed_s: float
    violations: int
    violations_at_implausible: int
    implausible_frames: int
    stops: int
    braking_below_sp_s: float
    moves_done: int
    person_distance_m: float | None
    skipped: int
    placement: str
    moves_done_alone: int = 0

    @property
    def moves_per_min(self) -> float:
        """Cycle moves finished per minute with the person."""
        return self.moves_done / max(self.duration_s / 60.0, 1e-9)

    @property
    def moves_per_min_alone(self) -> float:
        """... with nobody in the cell."""
        return self.moves_done_alone / max(self.duration_s / 60.0, 1e-9)

    @property
    def productivity(self) -> float | None:
        """Moves with the person over moves alone (None: none alone either)."""
        return self.moves_done / self.moves_done_alone if self.moves_done_alone else None

    def to_json(self) -> dict[str, object]:
        """The JSON row (``hricell safety-check --json``)."""

        def r(v: float | None, nd: int = 4) -> float | None:
            return None if v is None else round(v, nd)

        return {
            "name": self.name,
            "path": self.path,
            "layout": self.layout,
            "duration_s": r(self.duration_s, 3),
            "min_separation_m": r(self.min_separation_m),
            "min_margin_m": r(self.min_margin_m),
            "min_margin_at_s": r(self.min_margin_at_s, 3),
            "time_stopped_s": r(self.time_stopped_s, 3),
            "time_slowed_s": r(self.time_slowed_s, 3),
            "violations": self.violations,
            "violations_at_implausible": self.violations_at_implausible,
            "implausible_frames": self.implausible_frames,
            "stops": self.stops,
            "braking_below_sp_s": r(self.braking_below_sp_s, 3),
            "moves_done": self.moves_done,
            "moves_per_min": r(self.moves_per_min, 2),
            "moves_per_min_alone": r(self.moves_per_min_alone, 2),
            "productivity": r(self.productivity, 3),
            "person_distance_m": r(self.person_distance_m, 3),
            "skipped_rows": self.skipped,
            "placement": self.placement,
        }


def run_check(
    stream: SkeletonStream,
    config: SafetyConfig,
    robot_path: Path,
    settings: CheckSettings = CheckSettings(),
) -> CheckResult:
    """Replay ``stream`` against the simulated pick-and-place cycle (module docstring),
    and the same cycle with nobody in the cell for the productivity.

    Args:
        stream: Skeletons in the robot base frame, stamps from 0.
        config: The supervisor's safety configuration.
        robot_path: The robot description file (the simulator's and the core's robot).
        settings: Rate, latency, duration, controller.
    """
    result = _replay(stream, config, robot_path, settings)
    # the same frames with nobody in them: the robot works alone, under the same core
    empty = [msgspec.structs.replace(m, people=()) for m in stream.messages]
    alone = _replay(dataclasses.replace(stream, messages=empty), config, robot_path, settings)
    return dataclasses.replace(result, moves_done_alone=alone.moves_done)


def _replay(
    stream: SkeletonStream, config: SafetyConfig, robot_path: Path, settings: CheckSettings
) -> CheckResult:
    """One replay of ``stream`` (module docstring)."""
    sim = CellSim(
        SimSettings(
            robot=str(robot_path.resolve()),
            cameras=(),
            people=(),
            joint_state_rate_hz=settings.rate_hz,
            controller=settings.controller,
        ),
        robot_path.resolve().parent,
    )
    robot = sim.arm.config
    core = SafetyCore(config, robot)
    stream, implausible = _judged(stream, config, settings.strict)
    checker = Checker(config, robot)
    period_ns = int(1e9 / settings.rate_hz)  # as CellSim steps its joint states
    dt_s = period_ns / 1e9
    end_ns = stream.stamps_ns[-1] + int(settings.latency_s * 1e9)
    if settings.max_seconds is not None:
        end_ns = min(end_ns, int(settings.max_seconds * 1e9))
    latency_ns = int(settings.latency_s * 1e9)
    n_cycles = end_ns // period_ns + 1
    next_msg = 0
    min_sep = math.inf
    min_margin = math.inf
    min_margin_at: float | None = None
    stopped_s = slowed_s = braking_below_s = 0.0
    violations = at_implausible = stops = 0
    was_stop = True  # the limiter starts latched: that stop is not counted
    stop_since_ns: int | None = None
    stop_deadline_ns = 0
    moves_done = 0
    last_tag = ""
    vmax = checker.arm.velocity_limits_rad_s
    held_stamp_ns: int | None = None
    held: Skeletons | None = None
    for k in range(n_cycles):
        t = k * period_ns
        joint_state: JointState | None = None
        q_true: Array | None = None
        tag = last_tag
        for out in sim.advance(t):
            if out.stream == "robot/joint_state":
                joint_state = out.msg  # type: ignore[assignment]
            elif out.stream == "sim/truth/joint_state":
                q_true = np.asarray(out.msg.position_rad)  # type: ignore[attr-defined]
            elif out.stream == "robot/status":
                tag = out.msg.task  # type: ignore[attr-defined]
        if tag != last_tag and last_tag:
            moves_done += 1
        last_tag = tag
        skeletons: Skeletons | None = None
        while next_msg < len(stream.messages) and (stream.stamps_ns[next_msg] + latency_ns <= t):
            skeletons = stream.messages[next_msg]
            next_msg += 1
        if skeletons is not None:
            held_stamp_ns = skeletons.stamp_ns
            held = skeletons
        # the supervisor knows the robot's current and next move, as the robot service
        bound = (
            sim.controller.speed_bound_rad_s(sim.next_cycle_move)
            if settings.planned_motion
            else None
        )
        override = core.step(
            t,
            skeletons=skeletons,
            joint_state=joint_state,
            motion_bound=None if bound is None else (t, bound),
        )
        qd = (
            np.asarray(joint_state.velocity_rad_s, dtype=float)
            if joint_state is not None and joint_state.velocity_rad_s
            else np.zeros(len(vmax))
        )
        moving = float(np.max(np.abs(qd))) > MOVING_RAD_S
        if override.scale <= 0.0:
            stopped_s += dt_s
            if stop_since_ns is None:
                stop_since_ns = t
                phi = float(np.max(np.abs(qd) / vmax))
                t_s = checker.braking.stopping_time_s(phi) if moving else 0.0
                stop_deadline_ns = t + int(t_s * 1e9) + period_ns
        else:
            stop_since_ns = None
            if override.scale < 1.0:
                slowed_s += dt_s
        if override.stop and not was_stop:
            stops += 1
        was_stop = override.stop
        if stop_since_ns is not None and moving and t > stop_deadline_ns:
            violations += 1  # (b): braking slower than the braking model
        truth = stream.truth_at(t)
        if truth is not None and truth.people and q_true is not None:
            body = checker.body(truth)
            # T_r runs from the sensing of the frame the supervisor holds: the part of
            # it already gone by now is not owed again.
            age_s = (t - held_stamp_ns) / 1e9 if held_stamp_ns is not None else 0.0
            t_r = max(config.ssm.reaction_time_at(age_s) - age_s, 0.0)
            res = checker.pairs(body, q_true, qd, 0.0, t_r)
            min_sep = min(min_sep, res.min_separation_m)
            if moving and stop_since_ns is None:
                i = stream.latest_index(t)
                jumped = implausible[i] or (i + 1 < len(implausible) and implausible[i + 1])
                unjudged = jumped or _appeared(truth, held)
                if res.override < 0.0:
                    # (a): faster than any override allows here, if the truth is motion
                    if unjudged:
                        at_implausible += 1
                    else:
                        violations += 1
                if not unjudged:
                    m = checker.margin(body, q_true, qd, min(min_margin, res.min_separation_m), t_r)
                    if m is not None and m < min_margin:
                        min_margin, min_margin_at = m, t / 1e9
            elif moving and res.override < 0.0:
                braking_below_s += dt_s
        sim.set_override(override.scale, override.stop, t)
    return CheckResult(
        name=stream.name,
        path=stream.path,
        layout=stream.layout,
        duration_s=(n_cycles - 1) * dt_s,
        cycles=n_cycles,
        min_separation_m=None if math.isinf(min_sep) else min_sep,
        min_margin_m=None if math.isinf(min_margin) else min_margin,
        min_margin_at_s=min_margin_at,
        time_stopped_s=stopped_s,
        time_slowed_s=slowed_s,
        violations=violations,
        violations_at_implausible=at_implausible,
        implausible_frames=sum(implausible),
        stops=stops,
        braking_below_sp_s=braking_below_s,
        moves_done=moves_done,
        person_distance_m=stream.person_distance_m,
        skipped=len(stream.skipped),
        placement=stream.placement,
    )


def _appeared(truth: Skeletons, held: Skeletons | None) -> bool:
    """Whether the truth holds a person the supervisor has not received: a track the
    held frame lacks, with nobody of the held frame within ``APPEARANCE_M`` of it (a
    re-identified body in the same place is the same person, not an appearance)."""
    seen = {} if held is None else {p.track_id: _centre(p) for p in held.people}
    for person in truth.people:
        if person.track_id in seen:
            continue
        c = _centre(person)
        if all(np.linalg.norm(c - o) > APPEARANCE_M for o in seen.values()):
            return True
    return False


def _centre(person: Person) -> Array:
    """Mean joint position, m."""
    return np.mean([j.position_m for j in person.joints], axis=0) if person.joints else np.zeros(3)


def _judged(
    stream: SkeletonStream, config: SafetyConfig, strict: bool
) -> tuple[SkeletonStream, list[bool]]:
    """The stream the check judges, and per message whether a joint in it is
    implausible (``safety.plausibility``): implausible joints keep their reported place
    but lose their velocity (the check never takes a jump for a speed). ``strict``:
    the stream as recorded, nothing implausible."""
    if strict:
        return stream, [False] * len(stream.messages)
    check = SkeletonPlausibility(config.plausibility)
    messages, flags = [], []
    for msg in stream.messages:
        res = check.step(msg)
        people = tuple(p for p in res.msg.people if p.track_id < GHOST_TRACK_OFFSET)
        messages.append(msgspec.structs.replace(res.msg, people=people))
        flags.append(bool(res.implausible))
    return dataclasses.replace(stream, messages=messages), flags
