"""The AR session: virtual parts taken, carried and placed by gesture ([HRI-3D] §5, §6.2).

A "take" creates the next part of the sequence in that hand; it follows the hand
(its centre ``hand_offset_m`` beyond the hand along the forearm, turned with the
forearm's heading) until a "place" fixes it. A placement is checked against the
robot's links, the fixed boxes and the parts already placed, each with
``clearance_m``; a colliding one is refused with an event naming what it would
hit, and the part stays in the hand. Placed parts persist: they are listed,
removed, reset, and saved to / loaded from JSON so a restart keeps them.

Pure: time from the caller's stamps, no I/O (the node saves the JSON).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from ar_overlay.config import ArSettings, FixedBox, PartSpec
from ar_overlay.geometry import Box, box_box_overlap, box_capsule_distance

__all__ = ["ArSession", "PartEvent", "VirtualPart"]

Array = NDArray[np.float64]
EventKind = Literal["created", "placed", "refused", "dropped", "removed", "reset", "assembled"]


@dataclass(frozen=True)
class VirtualPart:
    """One virtual part.

    Attributes:
        part_id: Unique id (counts up over the session).
        spec: Its kind.
        state: ``held`` or ``placed``.
        base_T_part: Its pose, base frame.
        holder: ``(track_id, hand)`` while held.
        last_seen_ns: When its hand was last seen (held parts).
    """

    part_id: int
    spec: PartSpec
    state: Literal["held", "placed"]
    base_T_part: Array
    holder: tuple[int, str] | None = None
    last_seen_ns: int = 0

    def box(self) -> Box:
        """Its collision box."""
        return Box(self.base_T_part, np.asarray(self.spec.size_m, dtype=float) / 2)


@dataclass(frozen=True)
class PartEvent:
    """Something that happened to a part (published on ``ar/events``)."""

    stamp_ns: int
    kind: EventKind
    part_id: int
    part: str
    position_m: tuple[float, float, float]
    reason: str = ""


def _fixed_box(f: FixedBox) -> Box:
    c, s = np.cos(f.yaw_rad), np.sin(f.yaw_rad)
    t = np.eye(4)
    t[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    t[:3, 3] = f.center_m
    return Box(t, np.asarray(f.size_m, dtype=float) / 2)


def _pose(position: Array, yaw_rad: float) -> Array:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    t = np.eye(4)
    t[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    t[:3, 3] = position
    return t


@dataclass
class _Robot:
    p0: Array = field(default_factory=lambda: np.zeros((0, 3)))
    p1: Array = field(default_factory=lambda: np.zeros((0, 3)))
    radius: Array = field(default_factory=lambda: np.zeros(0))
    names: tuple[str, ...] = ()


class ArSession:
    """The virtual parts of one cell.

    Args:
        settings: Parts, obstacles, clearances.
    """

    def __init__(self, settings: ArSettings) -> None:
        self.settings = settings
        self.parts: dict[int, VirtualPart] = {}
        self.next_id = 1
        self.next_spec = 0
        self.fixed = [(f.name, _fixed_box(f)) for f in settings.fixed]
        self.robot = _Robot()

    # --- the world --------------------------------------------------------------------
    def set_robot(self, p0_m: Array, p1_m: Array, radius_m: Array, names: tuple[str, ...]) -> None:
        """The robot's link capsules now (from its joint state), base frame."""
        self.robot = _Robot(np.asarray(p0_m), np.asarray(p1_m), np.asarray(radius_m), names)

    def held_by(self, track_id: int, hand: str) -> VirtualPart | None:
        """The part ``hand`` of ``track_id`` holds, if any."""
        for p in self.parts.values():
            if p.state == "held" and p.holder == (track_id, hand):
                return p
        return None

    def _in_hand(self, spec: PartSpec, hand_m: Array, elbow_m: Array | None) -> Array:
        """A part's pose in a hand: beyond it along the forearm, turned with its heading."""
        hand_m = np.asarray(hand_m, dtype=float)
        yaw = 0.0
        centre = hand_m.copy()
        if elbow_m is not None:
            fore = hand_m - np.asarray(elbow_m, dtype=float)
            n = float(np.linalg.norm(fore))
            if n > 1e-6:
                centre = hand_m + fore / n * self.settings.hand_offset_m
                if np.hypot(fore[0], fore[1]) > 1e-3:
                    yaw = float(np.arctan2(fore[1], fore[0]))
        return _pose(centre, yaw)

    # --- gestures ---------------------------------------------------------------------
    def take(
        self, stamp_ns: int, track_id: int, hand: str, hand_m: Array, elbow_m: Array | None = None
    ) -> list[PartEvent]:
        """A take gesture: the next part appears in that hand (one part per hand)."""
        if self.held_by(track_id, hand) is not None:
            return []
        spec = self.settings.parts[self.next_spec % len(self.settings.parts)]
        part = VirtualPart(
            self.next_id,
            spec,
            "held",
            self._in_hand(spec, hand_m, elbow_m),
            (track_id, hand),
            stamp_ns,
        )
        self.parts[part.part_id] = part
        self.next_id += 1
        self.next_spec += 1
        return [self._event(stamp_ns, "created", part)]

    def hand_seen(
        self, stamp_ns: int, track_id: int, hand: str, hand_m: Array, elbow_m: Array | None
    ) -> None:
        """A tracked hand's position: the part it holds follows."""
        part = self.held_by(track_id, hand)
        if part is not None:
            pose = self._in_hand(part.spec, hand_m, elbow_m)
            self.parts[part.part_id] = replace(part, base_T_part=pose, last_seen_ns=stamp_ns)

    def expire(self, stamp_ns: int) -> list[PartEvent]:
        """Drop held parts whose hand has not been seen for ``stale_hand_s``."""
        events = []
        limit = int(self.settings.stale_hand_s * 1e9)
        for part in list(self.parts.values()):
            if part.state == "held" and stamp_ns - part.last_seen_ns > limit:
                del self.parts[part.part_id]
                events.append(self._event(stamp_ns, "dropped", part, "its hand was lost"))
        return events

    def place(self, stamp_ns: int, track_id: int, hand: str) -> list[PartEvent]:
        """A place gesture: the part in that hand stays where it is, if nothing is in the way.

        A person holding one part places it whichever arm made the gesture: depth
        trackers swap left and right when the arms cross or point at the camera.
        """
        part = self.held_by(track_id, hand)
        if part is None:
            mine = [
                p
                for p in self.parts.values()
                if p.state == "held" and p.holder and p.holder[0] == track_id
            ]
            if len(mine) != 1:
                return []
            part = mine[0]
        pose = self._settled(part)
        candidate = replace(part, base_T_part=pose)
        hit = self.collision(candidate)
        if hit:
            return [self._event(stamp_ns, "refused", candidate, f"it would hit {hit}")]
        placed = replace(candidate, state="placed", holder=None)
        self.parts[part.part_id] = placed
        events = [self._event(stamp_ns, "placed", placed)]
        target = placed.spec.target
        if target is not None:
            gap = float(np.linalg.norm(pose[:3, 3] - np.asarray(target.position_m)))
            if gap <= target.tolerance_m:
                events.append(self._event(stamp_ns, "assembled", placed, f"{gap * 1000:.0f} mm"))
        return events

    def _settled(self, part: VirtualPart) -> Array:
        """Its pose when let go: set down on a fixed box's top if just above it."""
        pose = part.base_T_part.copy()
        if not self.settings.rest_on_surfaces:
            return pose
        half_h = part.spec.size_m[2] / 2
        for _, box in self.fixed:
            top = box.centre[2] + box.half_m[2]
            local = (pose[:3, 3] - box.centre) @ box.axes
            over = np.all(np.abs(local[:2]) <= box.half_m[:2])
            gap = pose[2, 3] - half_h - top
            if over and -half_h <= gap <= self.settings.snap_m:
                # Twice the clearance: the grown box must not touch what it rests on.
                pose[2, 3] = top + half_h + 2 * self.settings.clearance_m
                pose[:3, :3] = _pose(pose[:3, 3], np.arctan2(pose[1, 0], pose[0, 0]))[:3, :3]
        return pose

    def collision(self, part: VirtualPart) -> str:
        """What ``part`` would hit with its clearance ("" = nothing)."""
        box = part.box()
        grown = box.inflated(self.settings.clearance_m)
        for i in range(len(self.robot.radius)):
            d = box_capsule_distance(
                box, self.robot.p0[i], self.robot.p1[i], float(self.robot.radius[i])
            )
            if d < self.settings.clearance_m:
                return f"the robot's {self.robot.names[i]} ({d * 1000:.0f} mm away)"
        for name, fixed in self.fixed:
            if box_box_overlap(grown, fixed):
                return f"the {name}"
        for other in self.parts.values():
            if (
                other.state == "placed"
                and other.part_id != part.part_id
                and box_box_overlap(grown, other.box())
            ):
                return f"part {other.part_id} ({other.spec.name})"
        return ""

    # --- commands ---------------------------------------------------------------------
    def remove(self, stamp_ns: int, part_id: int) -> list[PartEvent]:
        """Remove one part."""
        part = self.parts.pop(part_id, None)
        return [] if part is None else [self._event(stamp_ns, "removed", part)]

    def reset(self, stamp_ns: int) -> list[PartEvent]:
        """Remove every part and start the sequence again."""
        self.parts.clear()
        self.next_spec = 0
        return [PartEvent(stamp_ns, "reset", 0, "", (0.0, 0.0, 0.0))]

    def placed(self) -> list[VirtualPart]:
        """The placed parts, by id."""
        return sorted(
            (p for p in self.parts.values() if p.state == "placed"), key=lambda p: p.part_id
        )

    def _event(
        self, stamp_ns: int, kind: EventKind, part: VirtualPart, reason: str = ""
    ) -> PartEvent:
        pos = part.base_T_part[:3, 3]
        return PartEvent(
            stamp_ns,
            kind,
            part.part_id,
            part.spec.name,
            (float(pos[0]), float(pos[1]), float(pos[2])),
            reason,
        )

    # --- persistence ------------------------------------------------------------------
    def to_json(self) -> str:
        """The placed parts and the sequence position (held parts are not kept)."""
        doc: dict[str, Any] = {
            "schema": "hricell.ar_session/1",
            "next_id": self.next_id,
            "next_spec": self.next_spec,
            "placed": [
                {"id": p.part_id, "part": p.spec.name, "base_T_part": p.base_T_part.tolist()}
                for p in self.placed()
            ],
        }
        return json.dumps(doc, indent=1)

    def load_json(self, text: str, source: str = "<session>") -> None:
        """Restore what :meth:`to_json` saved.

        Raises:
            ValueError: ``source:field: problem`` for a bad document.
        """
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{source}: not JSON ({exc})") from None
        if not isinstance(doc, dict) or doc.get("schema") != "hricell.ar_session/1":
            raise ValueError(f"{source}:schema: expected 'hricell.ar_session/1'")
        specs = {s.name: s for s in self.settings.parts}
        parts = {}
        for i, row in enumerate(doc.get("placed", [])):
            try:
                spec = specs[row["part"]]
                pose = np.asarray(row["base_T_part"], dtype=float)
                if pose.shape != (4, 4) or not np.isfinite(pose).all():
                    raise ValueError("base_T_part is not a finite 4x4")
                parts[int(row["id"])] = VirtualPart(int(row["id"]), spec, "placed", pose)
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"{source}:placed[{i}]: {exc}") from None
        self.parts = parts
        self.next_id = max(int(doc.get("next_id", 1)), max(parts, default=0) + 1)
        self.next_spec = int(doc.get("next_spec", 0))
