"""Tracked people as capsules for the separation check: the 15-capsule body of
``kinematics.body`` per person, a sphere around every joint no capsule covers, and per
joint what the safety formula needs (velocity and covariance, and whether each is
measured).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from itertools import chain

import numpy as np
from numpy.typing import NDArray

from bus.messages.human import Skeletons
from kinematics.body import BONES
from safety.config import SsmConfig
from safety.errors import SafetyInputError

__all__ = ["BodyCapsules", "capsules_from_skeletons"]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class BodyCapsules:
    """Every tracked person's capsules in one skeleton message, as arrays.

    Attributes:
        p0: First capsule ends (B, 3), metres, in the message frame.
        p1: Second capsule ends (B, 3), metres.
        radius: Radii (B,), metres.
        joint_a: Joint index (into the per-joint arrays) of each capsule's first end.
        joint_b: ... of its second end (equal to ``joint_a`` for a sphere).
        names: Capsule names (bone names, or the joint name for a sphere).
        track_ids: Track id of each capsule's person.
        velocity_m_s: Per joint velocity (J, 3), m/s.
        velocity_known: Per joint: the velocity is measured and usable.
        covariance_m2: Per joint covariance (J, 3, 3), m².
        covariance_known: Per joint: the covariance is given and usable.
    """

    p0: Array
    p1: Array
    radius: Array
    joint_a: IntArray
    joint_b: IntArray
    names: tuple[str, ...]
    track_ids: tuple[int, ...]
    velocity_m_s: Array
    velocity_known: BoolArray
    covariance_m2: Array
    covariance_known: BoolArray

    def __len__(self) -> int:
        return len(self.radius)


_EMPTY3 = np.empty((0, 3))
_NO_COV = (0.0,) * 9


@lru_cache(maxsize=256)
def _layout(
    joint_names: tuple[str, ...], sphere_radius_m: float
) -> tuple[tuple[int, ...], tuple[int, ...], tuple[float, ...], tuple[str, ...]]:
    """Capsules of one person with these joints (in this order): local joint indices of
    each end, radii, names. Cached: a tracker sends the same joints frame after frame."""
    index = {n: k for k, n in enumerate(joint_names)}
    ia: list[int] = []
    ib: list[int] = []
    radius: list[float] = []
    names: list[str] = []
    covered: set[str] = set()
    for name, a, b, r in BONES:
        if a in index and b in index:
            ia.append(index[a])
            ib.append(index[b])
            radius.append(r)
            names.append(name)
            covered.update((a, b))
    for jname, k in index.items():
        if jname not in covered:
            ia.append(k)
            ib.append(k)
            radius.append(sphere_radius_m)
            names.append(jname)
    return tuple(ia), tuple(ib), tuple(radius), tuple(names)


def capsules_from_skeletons(msg: Skeletons, config: SsmConfig) -> BodyCapsules:
    """Capsules and joint data of every person in ``msg``.

    Args:
        msg: The skeletons, already known to be in the robot base frame.
        config: Which joints count as measured (confidence, speed source) and the
            radius of spheres around uncovered joints.

    Returns:
        The capsules (none if nobody is tracked).

    Raises:
        SafetyInputError: A person without joints, or a non-finite or malformed
            position, velocity, confidence or covariance (messages are checked when
            decoded; this guards against values that bypassed that), or a person
            whose every joint is below ``lost_person_confidence``.
    """
    joints = [j for person in msg.people for j in person.joints]
    ia: list[int] = []
    ib: list[int] = []
    radius: list[float] = []
    names: list[str] = []
    tracks: list[int] = []
    owner: list[int] = []
    offset = 0
    for person in msg.people:
        count = len(person.joints)
        if not count:
            raise SafetyInputError("skeletons", f"person {person.track_id} has no joints")
        la, lb, lr, ln = _layout(
            tuple(j.name for j in person.joints), config.unattached_joint_radius_m
        )
        ia.extend(offset + k for k in la)
        ib.extend(offset + k for k in lb)
        radius.extend(lr)
        names.extend(ln)
        tracks.extend([person.track_id] * len(la))
        owner.extend([person.track_id] * count)
        offset += count
    n = len(joints)
    covs = [j.covariance_m2 or _NO_COV for j in joints]
    if any(len(c) != 9 for c in covs):
        k = next(k for k, c in enumerate(covs) if len(c) != 9)
        raise SafetyInputError(
            "skeletons",
            f"person {owner[k]} joint {joints[k].name}: covariance has {len(covs[k])} "
            "entries, expected 9",
        )
    # One pass over the joints into (n, 16): position, velocity, confidence, covariance.
    flat = np.fromiter(
        chain.from_iterable(
            chain(j.position_m, j.velocity_m_s, (j.confidence,), c)
            for j, c in zip(joints, covs, strict=True)
        ),
        float,
        16 * n,
    ).reshape(n, 16)
    pos, vel, conf = flat[:, 0:3], flat[:, 3:6], flat[:, 6]
    cov = flat[:, 7:16].reshape(n, 3, 3)
    has_cov = np.array([bool(j.covariance_m2) for j in joints], dtype=np.bool_)
    bad = ~(
        np.isfinite(flat).all(axis=1)
        & (conf >= 0.0)
        & (conf <= 1.0)
        & (flat[:, (7, 11, 15)] >= 0.0).all(axis=1)
    )
    if bad.any():
        k = int(np.argmax(bad))
        j = joints[k]
        raise SafetyInputError(
            "skeletons",
            f"person {owner[k]} joint {j.name}: a non-finite or out-of-range value: "
            f"position {j.position_m}, velocity {j.velocity_m_s}, confidence "
            f"{j.confidence}, covariance {j.covariance_m2}",
        )
    start = 0
    for person in msg.people:
        count = len(person.joints)
        if float(conf[start : start + count].max()) < config.lost_person_confidence:
            raise SafetyInputError(
                "skeletons",
                f"person {person.track_id}: every joint's confidence is below "
                f"{config.lost_person_confidence} (the tracker has lost them)",
            )
        start += count
    confident = conf >= config.min_joint_confidence
    # A zero velocity is what trackers without a velocity estimate publish.
    moving = (vel != 0.0).any(axis=1)
    tracked = config.human_speed_source == "tracked"
    a = np.array(ia, dtype=np.int64)
    b = np.array(ib, dtype=np.int64)
    return BodyCapsules(
        p0=pos[a] if len(a) else _EMPTY3,
        p1=pos[b] if len(b) else _EMPTY3,
        radius=np.array(radius, dtype=float),
        joint_a=a,
        joint_b=b,
        names=tuple(names),
        track_ids=tuple(tracks),
        velocity_m_s=np.ascontiguousarray(vel),
        velocity_known=confident & moving & tracked,
        covariance_m2=np.ascontiguousarray(cov),
        covariance_known=confident & has_cov,
    )
