"""Skeleton messages held per source, each checked for freshness on its own.

A cell with several depth cameras runs one skeleton tracker per camera; each
publishes ``human/skeletons`` with its own ``source`` (the tracker's instance
name). The supervisor holds the newest message of every source and evaluates
everyone any of them tracks: a person seen by two cameras counts twice, which can
only make the robot slower. It fails closed per source: the robot stops while any
held source is stale, invalid or stamped in the future, and while a source the
cell expects has not sent yet. A source once seen is held for good, so a tracker
that dies stops the robot instead of silently dropping out of the decision. Where
the cell lists its sources, a message from any other is not taken (the supervisor
node counts it as rejected): one stray or misnamed publisher would otherwise be
held for good and keep the robot stopped until the supervisor restarts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bus.messages.human import Skeletons
from safety.config import SafetyConfig
from safety.errors import SafetyInputError
from safety.skeleton_capsules import BodyCapsules, capsules_from_skeletons

__all__ = ["SkeletonSources", "merge_bodies"]


@dataclass(frozen=True)
class _Held:
    stamp_ns: int
    body: BodyCapsules | None
    fault: str


def merge_bodies(bodies: list[BodyCapsules]) -> BodyCapsules:
    """One capsule set of every person in ``bodies`` (joint indices renumbered).

    Args:
        bodies: Capsule sets of separate skeleton messages, at least one.
    """
    if len(bodies) == 1:
        return bodies[0]
    offsets = np.cumsum([0] + [len(b.velocity_m_s) for b in bodies[:-1]])
    return BodyCapsules(
        p0=np.concatenate([b.p0 for b in bodies]).reshape(-1, 3),
        p1=np.concatenate([b.p1 for b in bodies]).reshape(-1, 3),
        radius=np.concatenate([b.radius for b in bodies]),
        joint_a=np.concatenate([b.joint_a + o for b, o in zip(bodies, offsets, strict=True)]),
        joint_b=np.concatenate([b.joint_b + o for b, o in zip(bodies, offsets, strict=True)]),
        names=tuple(n for b in bodies for n in b.names),
        track_ids=tuple(t for b in bodies for t in b.track_ids),
        velocity_m_s=np.ascontiguousarray(
            np.concatenate([b.velocity_m_s for b in bodies]).reshape(-1, 3)
        ),
        velocity_known=np.concatenate([b.velocity_known for b in bodies]),
        covariance_m2=np.ascontiguousarray(
            np.concatenate([b.covariance_m2 for b in bodies]).reshape(-1, 3, 3)
        ),
        covariance_known=np.concatenate([b.covariance_known for b in bodies]),
    )


class SkeletonSources:
    """The newest skeleton message of every source, as capsules.

    Args:
        config: The safety configuration (frame, SSM parameters, freshness).
        expected: Sources (``Skeletons.source``) that must have sent before the robot
            may move; others are taken in and held once they send.
    """

    def __init__(self, config: SafetyConfig, expected: tuple[str, ...] = ()) -> None:
        if len(set(expected)) != len(expected):
            raise ValueError(f"skeleton sources listed twice: {list(expected)}")
        self.config = config
        self.expected = expected
        self._held: dict[str, _Held] = {}
        self._merged: tuple[BodyCapsules, tuple[str, ...]] | None = None

    def take(self, msg: Skeletons) -> None:
        """Hold ``msg`` for its source (ignored if older than the one held from it, or
        if the cell lists its sources and this is not one of them)."""
        if self.expected and msg.source not in self.expected:
            return
        held = self._held.get(msg.source)
        if held is not None and msg.stamp_ns < held.stamp_ns:
            return
        try:
            if msg.frame_id != self.config.frame_id:
                raise SafetyInputError(
                    "skeletons",
                    f"frame_id {msg.frame_id!r}, expected {self.config.frame_id!r}",
                )
            self._held[msg.source] = _Held(
                msg.stamp_ns, capsules_from_skeletons(msg, self.config.ssm), ""
            )
        except SafetyInputError as exc:
            self._held[msg.source] = _Held(msg.stamp_ns, None, str(exc))
        self._merged = None

    def held_stamp_ns(self, source: str) -> int | None:
        """The stamp of the message held from ``source`` (None: none yet)."""
        held = self._held.get(source)
        return None if held is None else held.stamp_ns

    @property
    def stamp_ns(self) -> int | None:
        """The oldest held source's stamp: the age of the stalest input a decision uses."""
        return min((h.stamp_ns for h in self._held.values()), default=None)

    @property
    def sources(self) -> tuple[str, ...]:
        """The sources held, sorted."""
        return tuple(sorted(self._held))

    def faults(self, now_ns: int) -> list[str]:
        """Why the held skeletons cannot be used at tick ``now_ns`` (empty if they can)."""
        fr = self.config.freshness
        if not self._held and not self.expected:
            return ["no skeletons yet"]
        faults = [f"no skeletons from {s!r} yet" for s in self.expected if s not in self._held]
        named = len(self._held) > 1 or bool(self.expected)
        for source in self.sources:
            held = self._held[source]
            where = f" (from {source!r})" if named else ""
            if held.fault:
                faults.append(held.fault + where)
            age_s = (now_ns - held.stamp_ns) / 1e9
            if age_s > fr.skeletons_max_age_s:
                faults.append(
                    f"skeletons stale: {age_s:.3f} s old > {fr.skeletons_max_age_s} s{where}"
                )
            elif -age_s > fr.max_future_s:
                faults.append(f"skeletons stamped {-age_s:.3f} s ahead of the tick{where}")
        return faults

    def body(self) -> tuple[BodyCapsules, tuple[str, ...]]:
        """Everyone tracked, and each capsule's source; only when :meth:`faults` is empty."""
        if self._merged is None:
            order = self.sources
            bodies = []
            for s in order:
                body = self._held[s].body
                assert body is not None, "body() asked for while a source is faulty"
                bodies.append(body)
            names = tuple(s for s, b in zip(order, bodies, strict=True) for _ in range(len(b)))
            self._merged = (merge_bodies(bodies), names)
        return self._merged
