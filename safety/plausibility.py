"""Plausibility of tracked skeletons: which joints a tracker reported where no person
could have moved them, and what the supervisor takes instead.

Real trackers glitch: near its range limit a Kinect v2 reports a *Tracked* spine base
at 2.94 m, then 0.57 m, then 2.20 m, 33 ms apart (docs/safety.md). A joint is
**implausible** in a frame when

- it is further from where it last was plausible than a person can move it in the
  time between: ``max_speed_m_s * dt + jitter_m`` (the speed bound well above human
  motion, the jitter the tracker's own noise between two frames), or
- a bone it belongs to changed length by more than ``bone_tolerance`` of the
  track's reference length plus ``jitter_m``, and it moved further than the bone's
  other end since both were plausible.

A fast *reported* velocity alone is not implausible: it can only make the robot
slower. A joint back from a jump gets the velocity from where it was last plausible,
not the tracker's, which spans the jump.

The response is fail-safe: an implausible joint is taken as present both where it
was last plausible (a *ghost*, held ``hold_s``) and where it is now reported, each with
its velocity unmeasured (the supervisor's configured human speed), never its reported
or implied velocity. A joint implausible for ``hold_s`` is re-anchored where it is
reported (the person is there now). A track id never seen before is a new appearance,
not a motion, and is plausible. The core is per skeleton source; time is the
messages' stamps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.messages.human import Person, SkeletonJoint, Skeletons
from kinematics.body import BONES
from safety.config import PlausibilityConfig

__all__ = ["GHOST_TRACK_OFFSET", "PlausibilityResult", "SkeletonPlausibility"]

Array = NDArray[np.float64]

#: Ghost persons (last plausible places) get track ids from here up.
GHOST_TRACK_OFFSET = 1_000_000
_ZERO = (0.0, 0.0, 0.0)


@dataclass
class _Joint:
    stamp_ns: int  # when it was last plausible
    position_m: Array
    implausible_since_ns: int | None = None


@dataclass
class _Track:
    joints: dict[str, _Joint] = field(default_factory=dict)
    bones_m: dict[str, float] = field(default_factory=dict)  # reference lengths
    last_stamp_ns: int = 0


@dataclass(frozen=True)
class PlausibilityResult:
    """One message after the check.

    Attributes:
        msg: What the supervisor takes: implausible joints with their velocity
            unmeasured, and a ghost person per track with an implausible joint (its
            joints at their last plausible places).
        implausible: ``(track id, joint name)`` of the implausible joints.
    """

    msg: Skeletons
    implausible: tuple[tuple[int, str], ...]


class SkeletonPlausibility:
    """The plausibility check of one source's messages (module doc).

    Args:
        config: The bounds.
    """

    def __init__(self, config: PlausibilityConfig) -> None:
        self.config = config
        self._tracks: dict[int, _Track] = {}
        #: Frames with at least one implausible joint, and implausible joints, so far.
        self.implausible_frames = 0
        self.implausible_joints = 0

    def step(self, msg: Skeletons) -> PlausibilityResult:
        """Check ``msg`` (newer than the last one) and return what to use instead."""
        cfg = self.config
        t = msg.stamp_ns
        people: list[Person] = []
        ghosts: list[Person] = []
        flagged: list[tuple[int, str]] = []
        for person in msg.people:
            track = self._tracks.get(person.track_id)
            pos: dict[str, Array] = {
                j.name: np.asarray(j.position_m, dtype=float) for j in person.joints
            }
            if track is None or t - track.last_stamp_ns > cfg.forget_s * 1e9:
                track = self._tracks[person.track_id] = _Track()  # a new appearance
            bad = self._implausible(track, person, pos, t)
            joints = []
            ghost = []
            for j in person.joints:
                state = track.joints.get(j.name)
                if j.name in bad and state is not None:
                    flagged.append((person.track_id, j.name))
                    if state.implausible_since_ns is None:
                        state.implausible_since_ns = t
                    if t - state.implausible_since_ns >= cfg.hold_s * 1e9:
                        track.joints[j.name] = _Joint(t, pos[j.name])  # re-anchored
                    else:
                        ghost.append(
                            SkeletonJoint(
                                name=j.name,
                                position_m=tuple(state.position_m.tolist()),  # type: ignore[arg-type]
                                confidence=j.confidence,
                            )
                        )
                    joints.append(msgspec.structs.replace(j, velocity_m_s=_ZERO))
                    continue
                if (
                    state is not None
                    and state.implausible_since_ns is not None
                    and t > state.stamp_ns
                ):
                    # back from a jump: the tracker's velocity spans the jump; the one
                    # from where it was last plausible does not
                    v = (pos[j.name] - state.position_m) / ((t - state.stamp_ns) / 1e9)
                    joints.append(msgspec.structs.replace(j, velocity_m_s=tuple(v.tolist())))
                else:
                    joints.append(j)
                track.joints[j.name] = _Joint(t, pos[j.name])
            self._update_bones(track, pos, bad)
            track.last_stamp_ns = t
            people.append(msgspec.structs.replace(person, joints=tuple(joints)))
            if ghost:
                ghosts.append(
                    Person(track_id=GHOST_TRACK_OFFSET + person.track_id, joints=tuple(ghost))
                )
        if flagged:
            self.implausible_frames += 1
            self.implausible_joints += len(flagged)
        out = msgspec.structs.replace(msg, people=tuple(people + ghosts)) if flagged else msg
        return PlausibilityResult(out, tuple(flagged))

    def _implausible(
        self, track: _Track, person: Person, pos: dict[str, Array], t: int
    ) -> set[str]:
        cfg = self.config
        bad: set[str] = set()
        moved: dict[str, float] = {}
        for j in person.joints:
            state = track.joints.get(j.name)
            if state is None:
                continue
            dist = float(np.linalg.norm(pos[j.name] - state.position_m))
            moved[j.name] = dist
            dt = (t - state.stamp_ns) / 1e9
            if dist > cfg.max_speed_m_s * dt + cfg.jitter_m:
                bad.add(j.name)
        for bone, a, b, _ in BONES:
            ref = track.bones_m.get(bone)
            if ref is None or a not in pos or b not in pos:
                continue
            length = float(np.linalg.norm(pos[a] - pos[b]))
            if abs(length - ref) > cfg.bone_tolerance * ref + cfg.jitter_m:
                # the end that moved further since it was plausible is the wrong one
                bad.add(a if moved.get(a, 0.0) >= moved.get(b, 0.0) else b)
        return bad

    def _update_bones(self, track: _Track, pos: dict[str, Array], bad: set[str]) -> None:
        for bone, a, b, _ in BONES:
            if a in pos and b in pos and a not in bad and b not in bad:
                length = float(np.linalg.norm(pos[a] - pos[b]))
                ref = track.bones_m.get(bone)
                track.bones_m[bone] = length if ref is None else 0.9 * ref + 0.1 * length
