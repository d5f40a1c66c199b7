"""3D cell viewer core: bus messages in, scene operations out (no meshcat here).

The scene: the table, the robot's link capsules (a cylinder and two spheres each),
the protective envelope (each link grown by S_p, translucent, green to red as the
speed override falls), every tracked person's body capsules, the virtual parts
(``ar/parts``; translucent while held) and the real parts (``ar/real_parts``).
Objects are created once and then only moved; a person not seen for
``forget_after_s`` is deleted. :meth:`ViewerCore.frame` returns what changed since
the last frame, so the node sends a few transforms per update, not the scene.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from typing import Literal

import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.messages import ArParts, JointState, RealParts, Skeletons, SpeedOverride
from kinematics import ArmCapsules, ArmModel
from kinematics.body import body_capsules
from kinematics.robot_config import RobotConfig

__all__ = ["PERSON_COLOUR", "ROBOT_COLOUR", "SceneOp", "ViewerCore", "ViewerSettings"]

#: Drawing colours: a robot in its paint, people in a colour nothing else in the scene has.
ROBOT_COLOUR = 0xF0C800
PERSON_COLOUR = 0xD05A3C

Array = NDArray[np.float64]


class ViewerSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<name>]`` of kind ``viewer``.

    Attributes:
        robot: Robot description file (relative to the cell config).
        joint_state_stream: Joints to draw the robot at.
        skeletons_stream: People to draw.
        rate_hz: Scene updates per second.
        table_center_m: The table's centre, base frame.
        table_size_m: Its sides.
        forget_after_s: A person unseen this long is removed.
        bind: The IP address the viewer's web page is served on: loopback unless set
            (``0.0.0.0``: every interface, so anyone on the network sees the cell).
    """

    robot: str = "robots/lrmate200ib_opw.toml"
    joint_state_stream: str = "robot/joint_state"
    skeletons_stream: str = "human/skeletons"
    rate_hz: float = 20.0
    table_center_m: tuple[float, float, float] = (0.45, 0.0, 0.05)
    table_size_m: tuple[float, float, float] = (0.5, 0.9, 0.1)
    forget_after_s: float = 1.0
    bind: str = "127.0.0.1"

    def __post_init__(self) -> None:
        try:
            ipaddress.ip_address(self.bind)
        except ValueError:
            raise ValueError(f"bind {self.bind!r} is not an IP address") from None


@dataclass(frozen=True)
class SceneOp:
    """One change to the scene.

    Attributes:
        path: Scene path (``robot/upper_arm/body``).
        op: ``object`` (create or replace), ``transform`` or ``delete``.
        shape: For ``object``: ``box`` (size = sides), ``sphere`` (size = radius) or
            ``cylinder`` (size = height, radius; along its y axis, as meshcat's).
        size: See ``shape``.
        colour: 0xRRGGBB.
        opacity: 1 = opaque.
        transform: For ``transform``: ``base_T_object`` 4x4.
    """

    path: str
    op: Literal["object", "transform", "delete"]
    shape: Literal["box", "sphere", "cylinder"] | None = None
    size: tuple[float, ...] = ()
    colour: int = 0xFFFFFF
    opacity: float = 1.0
    transform: Array | None = None


def _along(p0: Array, p1: Array) -> Array:
    """The transform putting a y-axis cylinder centred at the origin between p0 and p1."""
    axis = p1 - p0
    n = float(np.linalg.norm(axis))
    y = axis / n if n > 1e-9 else np.array([0.0, 1.0, 0.0])
    helper = np.array([1.0, 0.0, 0.0]) if abs(y[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    x = np.cross(y, helper)
    x /= np.linalg.norm(x)
    z = np.cross(x, y)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, y, z, 0.5 * (p0 + p1)
    return t


def _pose(position: tuple[float, float, float], q: tuple[float, float, float, float]) -> Array:
    x, y, z, w = q
    t = np.eye(4)
    t[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    t[:3, 3] = position
    return t


def _at(p: Array) -> Array:
    t = np.eye(4)
    t[:3, 3] = p
    return t


class ViewerCore:
    """Keeps the newest state and turns it into scene operations.

    Args:
        robot: The robot description.
        settings: Viewer settings.
    """

    def __init__(self, robot: RobotConfig, settings: ViewerSettings) -> None:
        self.settings = settings
        self.capsules = ArmCapsules(ArmModel.from_config(robot))
        self._q: Array | None = None
        self._q_drawn: Array | None = None
        self._people: dict[int, tuple[int, dict[str, Array]]] = {}
        self._drawn_people: dict[int, tuple[str, ...]] = {}
        self._override: SpeedOverride | None = None
        self._envelope_key: tuple[int, int] | None = None
        self._started = False
        self._virtual: ArParts | None = None
        self._real: RealParts | None = None
        self._drawn_parts: dict[str, tuple[tuple[float, float, float], int, float]] = {}

    # --- inputs -----------------------------------------------------------------------
    def on_joint_state(self, msg: JointState) -> None:
        """The robot's joints."""
        self._q = np.asarray(msg.position_rad, dtype=float)

    def on_skeletons(self, msg: Skeletons) -> None:
        """Tracked people (base frame)."""
        for person in msg.people:
            joints: dict[str, Array] = {
                str(j.name): np.asarray(j.position_m, dtype=float) for j in person.joints
            }
            self._people[person.track_id] = (msg.stamp_ns, joints)

    def on_parts(self, msg: ArParts) -> None:
        """The virtual parts."""
        self._virtual = msg

    def on_real_parts(self, msg: RealParts) -> None:
        """The real parts found on the table."""
        self._real = msg

    def on_override(self, msg: SpeedOverride) -> None:
        """The speed override (colours the envelope, sizes it by S_p)."""
        self._override = msg

    # --- output -----------------------------------------------------------------------
    def frame(self, now_ns: int) -> list[SceneOp]:
        """What changed since the last frame."""
        ops: list[SceneOp] = []
        if not self._started:
            self._started = True
            s = self.settings
            ops.append(SceneOp("table", "object", "box", s.table_size_m, 0x96704A))
            ops.append(SceneOp("table", "transform", transform=_at(np.array(s.table_center_m))))
        ops += self._robot_ops()
        ops += self._people_ops(now_ns)
        ops += self._parts_ops()
        return ops

    def _parts_ops(self) -> list[SceneOp]:
        """Virtual parts (their colour, red-tinged while held) and real parts (grey)."""
        Look = tuple[tuple[float, float, float], int, float]
        want: dict[str, tuple[Look, Array]] = {}
        if self._virtual is not None:
            for p in self._virtual.parts:
                r, g, b = p.colour_rgb
                look = (p.size_m, (r << 16) | (g << 8) | b, 0.6 if p.state == "held" else 1.0)
                want[f"parts/virtual/{p.part_id}"] = (look, _pose(p.position_m, p.quaternion_xyzw))
        if self._real is not None:
            for i, rp in enumerate(self._real.parts):
                c, s_ = np.cos(rp.yaw_rad), np.sin(rp.yaw_rad)
                t = np.eye(4)
                t[:3, :3] = [[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]
                t[:3, 3] = rp.position_m
                want[f"parts/real/{i}"] = ((rp.size_m, 0x28A03C, 1.0), t)
        ops = []
        for path in list(self._drawn_parts):
            if path not in want:
                ops.append(SceneOp(path, "delete"))
                del self._drawn_parts[path]
        for path, (look, t) in want.items():
            if self._drawn_parts.get(path) != look:
                size, colour, opacity = look
                ops.append(SceneOp(path, "object", "box", tuple(size), colour, opacity))
                self._drawn_parts[path] = look
            ops.append(SceneOp(path, "transform", transform=t))
        return ops

    def _robot_ops(self) -> list[SceneOp]:
        if self._q is None:
            return []
        ops: list[SceneOp] = []
        caps = self.capsules.at(self._q)
        first = self._q_drawn is None
        moved = self._q_drawn is None or not np.allclose(self._q, self._q_drawn, atol=1e-5)
        ov = self._override
        scale = 1.0 if ov is None else ov.scale
        sp = 0.0 if ov is None or ov.protective_distance_m is None else ov.protective_distance_m
        # The envelope's look changes in steps (re-creating objects costs the browser).
        key = (round(scale * 10), round(min(sp, 2.0) * 20))
        new_envelope = key != self._envelope_key
        red = int(255 * (1 - scale))
        colour = (red << 16) | (int(200 * scale) << 8) | 40
        for i, name in enumerate(caps.names):
            p0, p1, r = caps.p0[i], caps.p1[i], float(caps.radius[i])
            length = float(np.linalg.norm(p1 - p0))
            if first:
                ops.append(
                    SceneOp(f"robot/{name}/body", "object", "cylinder", (length, r), ROBOT_COLOUR)
                )
                ops.append(SceneOp(f"robot/{name}/end0", "object", "sphere", (r,), ROBOT_COLOUR))
                ops.append(SceneOp(f"robot/{name}/end1", "object", "sphere", (r,), ROBOT_COLOUR))
            if new_envelope:
                grown = r + sp
                ops.append(
                    SceneOp(
                        f"envelope/{name}/body", "object", "cylinder", (length, grown), colour, 0.15
                    )
                )
                for end in ("end0", "end1"):
                    ops.append(
                        SceneOp(
                            f"envelope/{name}/{end}", "object", "sphere", (grown,), colour, 0.15
                        )
                    )
            if moved or new_envelope:
                body = _along(p0, p1)
                for root in ("robot", "envelope"):
                    ops.append(SceneOp(f"{root}/{name}/body", "transform", transform=body))
                    ops.append(SceneOp(f"{root}/{name}/end0", "transform", transform=_at(p0)))
                    ops.append(SceneOp(f"{root}/{name}/end1", "transform", transform=_at(p1)))
        self._envelope_key = key
        self._q_drawn = self._q.copy()
        return ops

    def _people_ops(self, now_ns: int) -> list[SceneOp]:
        ops: list[SceneOp] = []
        limit = int(self.settings.forget_after_s * 1e9)
        for track_id in list(self._people):
            stamp, joints = self._people[track_id]
            if now_ns - stamp > limit:
                del self._people[track_id]
                self._drawn_people.pop(track_id, None)
                ops.append(SceneOp(f"people/{track_id}", "delete"))
                continue
            bones = body_capsules(joints)
            names = tuple(b[0] for b in bones)
            if self._drawn_people.get(track_id) != names:
                for name, a, b, r in bones:
                    length = float(np.linalg.norm(b - a))
                    path = f"people/{track_id}/{name}"
                    ops.append(
                        SceneOp(path, "object", "cylinder", (max(length, 1e-3), r), PERSON_COLOUR)
                    )
                self._drawn_people[track_id] = names
            for name, a, b, _ in bones:
                ops.append(
                    SceneOp(f"people/{track_id}/{name}", "transform", transform=_along(a, b))
                )
        return ops

    def tracked(self) -> int:
        """People in the scene now."""
        return len(self._people)
