"""The cell drawn as Foxglove scene entities (``foxglove.SceneUpdate``), from hricell's
messages: people as body capsules and joints, the robot's link capsules, the protective
envelope (each link grown by S_p, coloured by the override), virtual and real parts,
fixed boxes (the table, the fixture). Built with foxglove-sdk's own message classes, so
the schemas are Foxglove's published ones."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    Duration,
    Pose,
    Quaternion,
    SceneEntity,
    SpherePrimitive,
    Timestamp,
    Vector3,
)
from numpy.typing import NDArray

from bus.messages import ArParts, RealParts, Skeletons
from kinematics.body import body_capsules
from kinematics.capsules import ArmCapsules
from kinematics.transforms import z_to_quaternion_xyzw

__all__ = [
    "PERSON_RGBA",
    "ROBOT_RGBA",
    "box_entity",
    "capsule_entity",
    "envelope_rgba",
    "link_capsules",
    "parts_entities",
    "people_entities",
    "timestamp",
]

Array = NDArray[np.float64]
ROBOT_RGBA = (0.94, 0.78, 0.0, 1.0)
PERSON_RGBA = (0.82, 0.35, 0.24, 1.0)


def timestamp(stamp_ns: int) -> Timestamp:
    """Foxglove's time of a nanosecond stamp."""
    return Timestamp(sec=stamp_ns // 1_000_000_000, nsec=stamp_ns % 1_000_000_000)


def _color(rgba: tuple[float, float, float, float]) -> Color:
    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _pose(p: Array, q_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)) -> Pose:
    return Pose(
        position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
        orientation=Quaternion(x=q_xyzw[0], y=q_xyzw[1], z=q_xyzw[2], w=q_xyzw[3]),
    )


def capsule_entity(
    entity_id: str,
    stamp_ns: int,
    frame_id: str,
    capsules: Iterable[tuple[Array, Array, float]],
    rgba: tuple[float, float, float, float],
    lifetime_s: float = 0.0,
    frame_locked: bool = False,
) -> SceneEntity:
    """One entity of capsules: a cylinder and two end spheres per ``(p0, p1, radius_m)``.

    Args:
        lifetime_s: Foxglove removes the entity this long after ``stamp_ns`` unless it
            is replaced (0: until replaced or deleted).
        frame_locked: It moves with its frame as new transforms come (a link's capsules,
            drawn once in the link's frame) rather than staying where it was drawn.
    """
    spheres, cylinders = [], []
    color = _color(rgba)
    for p0, p1, r in capsules:
        d = 2.0 * float(r)
        for p in (p0, p1):
            spheres.append(SpherePrimitive(pose=_pose(p), size=Vector3(x=d, y=d, z=d), color=color))
        axis = np.asarray(p1, dtype=float) - np.asarray(p0, dtype=float)
        length = float(np.linalg.norm(axis))
        if length > 1e-9:
            cylinders.append(
                CylinderPrimitive(
                    pose=_pose(
                        (np.asarray(p0) + np.asarray(p1)) / 2, z_to_quaternion_xyzw(axis / length)
                    ),
                    size=Vector3(x=d, y=d, z=length),
                    bottom_scale=1.0,
                    top_scale=1.0,
                    color=color,
                )
            )
    return SceneEntity(
        timestamp=timestamp(stamp_ns),
        frame_id=frame_id,
        id=entity_id,
        lifetime=Duration(sec=int(lifetime_s), nsec=int((lifetime_s % 1) * 1e9)),
        frame_locked=frame_locked,
        spheres=spheres,
        cylinders=cylinders,
    )


def people_entities(msg: Skeletons, ns: str, lifetime_s: float) -> list[SceneEntity]:
    """Each person's body capsules and joints, ``<ns>/<track id>``; they vanish
    ``lifetime_s`` after their last message (a lost person disappears)."""
    out = []
    for person in msg.people:
        joints = {str(j.name): np.asarray(j.position_m, dtype=float) for j in person.joints}
        caps = [(a, b, r) for _name, a, b, r in body_capsules(joints)]
        out.append(
            capsule_entity(
                f"{ns}/{person.track_id}", msg.stamp_ns, msg.frame_id, caps, PERSON_RGBA, lifetime_s
            )
        )
    return out


def link_capsules(caps: ArmCapsules) -> dict[str, list[tuple[Array, Array, float]]]:
    """The arm's capsules in their own frames: ``{frame: [(p0, p1, radius_m)]}``."""
    out: dict[str, list[tuple[Array, Array, float]]] = {}
    for k, frame in enumerate(caps.frames):
        out.setdefault(frame, []).append(
            (caps.local_p0[k], caps.local_p1[k], float(caps.radius[k]))
        )
    return out


def envelope_rgba(scale: float) -> tuple[float, float, float, float]:
    """The envelope's colour: green at full speed, through yellow, red at a stop."""
    s = min(max(scale, 0.0), 1.0)
    return (1.0 - s, 0.8 * s, 0.15, 0.2)


def box_entity(
    entity_id: str,
    stamp_ns: int,
    frame_id: str,
    center_m: Array,
    size_m: Array,
    rgba: tuple[float, float, float, float],
    q_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
) -> SceneEntity:
    """One box (a part, the table)."""
    return SceneEntity(
        timestamp=timestamp(stamp_ns),
        frame_id=frame_id,
        id=entity_id,
        cubes=[
            CubePrimitive(
                pose=_pose(np.asarray(center_m), q_xyzw),
                size=Vector3(x=float(size_m[0]), y=float(size_m[1]), z=float(size_m[2])),
                color=_color(rgba),
            )
        ],
    )


def parts_entities(msg: ArParts | RealParts, stamp_ns: int) -> list[tuple[str, SceneEntity]]:
    """Virtual parts (their colour, translucent while held) or real parts (green), as
    ``(id, entity)``: ``parts/virtual/<id>`` and ``parts/real/<camera>/<i>``."""
    out = []
    if isinstance(msg, ArParts):
        for p in msg.parts:
            r, g, b = (c / 255.0 for c in p.colour_rgb)
            a = 0.6 if p.state == "held" else 1.0
            q = tuple(float(v) for v in p.quaternion_xyzw)
            eid = f"parts/virtual/{p.part_id}"
            out.append((eid, box_entity(
                eid, stamp_ns, msg.frame_id or "base",
                np.asarray(p.position_m), np.asarray(p.size_m), (r, g, b, a), q,  # type: ignore[arg-type]
            )))  # fmt: skip
    else:
        for i, rp in enumerate(msg.parts):
            half = rp.yaw_rad / 2
            q = (0.0, 0.0, float(np.sin(half)), float(np.cos(half)))
            eid = f"parts/real/{msg.camera}/{i}"
            out.append((eid, box_entity(
                eid, stamp_ns, msg.frame_id or "base",
                np.asarray(rp.position_m), np.asarray(rp.size_m), (0.16, 0.63, 0.24, 1.0), q,
            )))  # fmt: skip
    return out
