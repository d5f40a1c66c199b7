"""A picture of a recording's 3D scene, drawn from its scene channels alone
(``hricell scene-picture``): what Foxglove's 3D panel would show at one moment.

Only ``foxglove.FrameTransforms``, ``foxglove.SceneUpdate`` and ``foxglove.PointCloud``
messages are read, with Foxglove's own protobuf classes, and they are applied as
Foxglove applies them: the newest transform of each frame, the newest entity of each
id on each topic (deletions remove it, a lifetime ends it), entities placed through
the transforms from their ``frame_id`` to ``base``. So the picture shows what the
recording's scene says and nothing from the cell's other streams.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from bus.errors import RecordingError
from bus.mcap_reader import RecordingReader
from kinematics.transforms import make_transform, quaternion_xyzw_to_matrix

__all__ = ["PictureStats", "SceneState", "scene_picture"]

_CLASSES: dict[str, Any] = {
    "foxglove.FrameTransforms": FrameTransforms,
    "foxglove.SceneUpdate": SceneUpdate,
    "foxglove.PointCloud": PointCloud,
}
_DELETE_ALL = 1  # foxglove.SceneEntityDeletion.Type.ALL


def _ns(t: Any) -> int:
    return int(t.seconds) * 1_000_000_000 + int(t.nanos)


def _pose_T(pose: Any) -> np.ndarray:
    q = pose.orientation
    quat = np.array([q.x, q.y, q.z, q.w]) if (q.x, q.y, q.z, q.w) != (0, 0, 0, 0) else None
    rot = np.eye(3) if quat is None else quaternion_xyzw_to_matrix(quat)
    p = pose.position
    return make_transform(rot, np.array([p.x, p.y, p.z]))


@dataclass
class SceneState:
    """The scene as Foxglove holds it after each message (pure: no I/O).

    Attributes:
        parent: Frame -> (its parent, parent_T_frame), the newest of each.
        entities: (topic, entity id) -> the newest entity.
        clouds: Topic -> the newest point cloud.
        reddest: (envelope red, log time ns) of the slowest override the scene's S_p
            envelope showed (its colour is the override: red at a stop).
    """

    parent: dict[str, tuple[str, np.ndarray]] = field(default_factory=dict)
    entities: dict[tuple[str, str], Any] = field(default_factory=dict)
    clouds: dict[str, Any] = field(default_factory=dict)
    reddest: tuple[float, int] = (-1.0, 0)

    def apply(self, topic: str, msg: Any, log_ns: int) -> None:
        """Take one decoded scene message, recorded at ``log_ns``."""
        if isinstance(msg, FrameTransforms):
            for t in msg.transforms:
                rot = quaternion_xyzw_to_matrix(
                    np.array([t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w])
                )
                tr = np.array([t.translation.x, t.translation.y, t.translation.z])
                self.parent[t.child_frame_id] = (t.parent_frame_id, make_transform(rot, tr))
        elif isinstance(msg, SceneUpdate):
            for d in msg.deletions:
                for key in [k for k in self.entities if k[0] == topic]:
                    if d.type == _DELETE_ALL or key[1] == d.id:
                        del self.entities[key]
            for e in msg.entities:
                self.entities[(topic, e.id)] = e
                if e.id.startswith("envelope/") and e.spheres:
                    red = e.spheres[0].color.r
                    if red > self.reddest[0]:
                        self.reddest = (red, log_ns)
        elif isinstance(msg, PointCloud):
            self.clouds[topic] = msg

    def base_T(self, frame: str) -> np.ndarray | None:
        """``base_T_frame`` through the newest transforms (None: it does not reach base)."""
        out, seen = np.eye(4), set()
        while frame != "base":
            if frame in seen or frame not in self.parent:
                return None
            seen.add(frame)
            parent, parent_T = self.parent[frame]
            out, frame = parent_T @ out, parent
        return out

    def live(self, at_ns: int) -> list[Any]:
        """The entities shown at ``at_ns``: those whose lifetime has not run out."""
        shown = []
        for e in self.entities.values():
            life = _ns(e.lifetime)
            if life == 0 or _ns(e.timestamp) + life >= at_ns:
                shown.append(e)
        return shown


@dataclass(frozen=True)
class PictureStats:
    """What one picture holds.

    Attributes:
        at_s: Its moment, seconds from the recording's first message.
        entities: Entities drawn.
        primitives: Spheres, cylinders and boxes drawn.
        points: Point cloud points drawn.
        unplaced: Entities or clouds whose frame does not reach ``base`` (not drawn).
    """

    at_s: float
    entities: int
    primitives: int
    points: int
    unplaced: int


#: Limits of the drawn cell, base frame, metres (x, y, z).
_LIMITS = ((-0.9, 2.1), (-1.5, 1.5), (0.0, 2.0))
#: Below this opacity a primitive is drawn as a wireframe: matplotlib sorts surfaces,
#: not pixels, so stacked translucent surfaces (the S_p envelope) would hide the arm.
_WIRE_BELOW_ALPHA = 0.5


def _rgba(c: Any) -> tuple[float, float, float, float]:
    return (c.r, c.g, c.b, max(c.a, 0.15))


def _surface(ax: Any, x: np.ndarray, y: np.ndarray, z: np.ndarray, rgba: tuple[float, ...]) -> None:
    if rgba[3] < _WIRE_BELOW_ALPHA:
        ax.plot_wireframe(x, y, z, color=(*rgba[:3], 0.35), linewidth=0.4)
    else:
        ax.plot_surface(x, y, z, color=rgba, linewidth=0, shade=True)


def _sphere(ax: Any, centre: np.ndarray, radius: float, rgba: tuple[float, ...]) -> None:
    u, v = np.mgrid[0 : 2 * np.pi : 9j, 0 : np.pi : 6j]
    _surface(
        ax,
        centre[0] + radius * np.cos(u) * np.sin(v),
        centre[1] + radius * np.sin(u) * np.sin(v),
        centre[2] + radius * np.cos(v),
        rgba,
    )


def _cylinder(
    ax: Any, T: np.ndarray, radius: float, length: float, rgba: tuple[float, ...]
) -> None:
    a, z = np.meshgrid(np.linspace(0, 2 * np.pi, 10), np.array([-length / 2, length / 2]))
    local = np.stack([radius * np.cos(a), radius * np.sin(a), z, np.ones_like(z)], axis=-1)
    w = local @ T.T
    _surface(ax, w[..., 0], w[..., 1], w[..., 2], rgba)


def _box(ax: Any, T: np.ndarray, size: np.ndarray, rgba: tuple[float, ...]) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    h = size / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    w = corners @ T[:3, :3].T + T[:3, 3]
    faces = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]]
    ax.add_collection3d(
        Poly3DCollection([w[f] for f in faces], facecolor=rgba, edgecolor=(0, 0, 0, 0.3))
    )


def _draw(ax: Any, state: SceneState, at_ns: int) -> tuple[int, int, int, int]:
    entities = primitives = points = unplaced = 0
    for e in state.live(at_ns):
        base_T = state.base_T(e.frame_id)
        if base_T is None:
            unplaced += 1
            continue
        entities += 1
        for s in e.spheres:
            centre = (base_T @ _pose_T(s.pose))[:3, 3]
            _sphere(ax, centre, s.size.x / 2, _rgba(s.color))
        for c in e.cylinders:
            _cylinder(ax, base_T @ _pose_T(c.pose), c.size.x / 2, c.size.z, _rgba(c.color))
        for b in e.cubes:
            size = np.array([b.size.x, b.size.y, b.size.z])
            _box(ax, base_T @ _pose_T(b.pose), size, _rgba(b.color))
        primitives += len(e.spheres) + len(e.cylinders) + len(e.cubes)
    for cloud in state.clouds.values():
        base_T = state.base_T(cloud.frame_id)
        if base_T is None:
            unplaced += 1
            continue
        xyz = np.frombuffer(cloud.data, "<f4").reshape(-1, 3).astype(float)
        w = xyz @ base_T[:3, :3].T + base_T[:3, 3]
        inside = np.all(
            [(w[:, i] >= lo) & (w[:, i] <= hi) for i, (lo, hi) in enumerate(_LIMITS)], axis=0
        )
        w = w[inside]
        ax.scatter(w[:, 0], w[:, 1], w[:, 2], s=1, c=w[:, 2], cmap="turbo", alpha=0.5)
        points += len(w)
    return entities, primitives, points, unplaced


def scene_picture(
    recording: Path,
    out_png: Path,
    at_s: float | None = None,
    view: tuple[float, float] = (22.0, -58.0),
) -> PictureStats:
    """Draw ``recording``'s scene at ``at_s`` into ``out_png``.

    Args:
        recording: An MCAP recording with scene channels (``hricell scene`` adds them
            to one without).
        out_png: The picture.
        at_s: Its moment, seconds from the first message; None: when the S_p envelope
            was reddest (the robot slowest for someone near), else the middle.
        view: Elevation and azimuth of the view, degrees.

    Raises:
        bus.errors.RecordingError: The recording cannot be read, or has no scene
            channel.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # Each scene message decoded once: (topic, message, log time), in log order.
    decoded = [
        (m.key, _CLASSES[m.schema].FromString(m.data), m.log_time_ns)
        for m in RecordingReader(recording).messages()
        if m.schema in _CLASSES
    ]
    if not decoded:
        raise RecordingError(
            str(recording),
            "no scene channel (foxglove.FrameTransforms, SceneUpdate, PointCloud); add "
            "them with `hricell scene`",
        )
    t0 = min(log_ns for _k, _m, log_ns in decoded)
    if at_s is None:
        probe = SceneState()
        for key, msg, log_ns in decoded:
            probe.apply(key, msg, log_ns)
        end = max(log_ns for _k, _m, log_ns in decoded)
        at_ns = probe.reddest[1] if probe.reddest[0] >= 0 else (t0 + end) // 2
    else:
        at_ns = t0 + int(at_s * 1e9)
    state = SceneState()
    for key, msg, log_ns in decoded:
        if log_ns > at_ns:
            break
        state.apply(key, msg, log_ns)
    fig = plt.figure(figsize=(8, 6), dpi=110)
    ax = fig.add_subplot(projection="3d")
    entities, primitives, points, unplaced = _draw(ax, state, at_ns)
    ax.set(xlim=_LIMITS[0], ylim=_LIMITS[1], zlim=_LIMITS[2])
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
    ax.set_box_aspect((3.0, 3.0, 2.0))
    ax.view_init(elev=view[0], azim=view[1])
    at = (at_ns - t0) / 1e9
    ax.set_title(f"{recording.name}: the recorded 3D scene at {at:.1f} s (base frame)")
    fig.tight_layout()
    fig.savefig(out_png)
    plt.close(fig)
    return PictureStats(round(at, 3), entities, primitives, points, unplaced)
