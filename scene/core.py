"""The scene core: hricell messages in, Foxglove scene messages out (no I/O).

Channels (keys under the cell's prefix, ``hricell/<cell>/scene/...``):

- ``scene/transforms`` (``foxglove.FrameTransforms``): ``base`` -> every frame of the arm
  at the joint state (``<frame>`` of the robot model: ``dh_1``..., ``flange``, ``tool``),
  at most ``transforms_hz``; ``base`` -> each camera's depth frame (``<camera>_depth``)
  and depth -> colour (``<camera>_rgb``), the frames the camera streams' messages name,
  with the first and then every ``static_period_s``.
- ``scene/entities`` (``foxglove.SceneUpdate``): the people (``people/<track>``), the
  robot's capsules (``robot``), the protective envelope (``envelope``: each capsule grown
  by the override's S_p, green to red as the override falls), the virtual and real
  parts, the fixed boxes.
- ``scene/truth`` (``foxglove.SceneUpdate``): the simulator's true people
  (``truth/<track>``), apart so the two can be compared.

Time is the messages' stamps; what each message yields is returned with its stamp, for
the caller to write or send.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from foxglove.messages import (
    FrameTransform,
    FrameTransforms,
    Quaternion,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    Vector3,
)
from numpy.typing import NDArray

from bus.messages import ArParts, JointState, Message, RealParts, Skeletons, SpeedOverride
from kinematics import ArmCapsules, ArmModel
from kinematics.transforms import matrix_to_quaternion_xyzw
from scene.entities import (
    ROBOT_RGBA,
    box_entity,
    capsule_entity,
    envelope_rgba,
    link_capsules,
    parts_entities,
    people_entities,
    timestamp,
)

__all__ = ["FixedBox", "SceneCore", "SceneOut", "SceneSettings"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class FixedBox:
    """A box that does not move (the table, the fixture), base frame, metres."""

    name: str
    center_m: tuple[float, float, float]
    size_m: tuple[float, float, float]
    rgba: tuple[float, float, float, float] = (0.59, 0.44, 0.29, 1.0)


@dataclass(frozen=True)
class SceneSettings:
    """How the scene is drawn.

    Attributes:
        transforms_hz: The arm's transforms at most this often (by the joint states'
            stamps); the joint state itself stays in the recording at its own rate.
        static_period_s: The cameras' transforms again this often (a viewer that
            starts mid-recording finds them).
        person_lifetime_s: A person not seen for this long disappears.
        boxes: Fixed boxes, drawn with the first update.
    """

    transforms_hz: float = 30.0
    static_period_s: float = 1.0
    person_lifetime_s: float = 0.5
    boxes: tuple[FixedBox, ...] = ()


@dataclass(frozen=True)
class SceneOut:
    """One scene message: its stream (``scene/transforms``...), the Foxglove message,
    and the stamp it belongs at (ns)."""

    stream: str
    msg: Any
    stamp_ns: int


def _transform(stamp_ns: int, parent: str, child: str, t: Array) -> FrameTransform:
    q = matrix_to_quaternion_xyzw(t[:3, :3])
    return FrameTransform(
        timestamp=timestamp(stamp_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=float(t[0, 3]), y=float(t[1, 3]), z=float(t[2, 3])),
        rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
    )


@dataclass
class SceneCore:
    """The scene's state: the arm's pose, the latest override, the parts drawn.

    Args:
        arm: The robot model.
        cameras: ``base_T_<frame>`` of each camera frame (``front_depth``, ``front_rgb``),
            and the parent each is given in (``base`` or the depth frame).
        settings: How it is drawn.
    """

    arm: ArmModel
    cameras: dict[str, tuple[str, Array]]
    settings: SceneSettings = field(default_factory=SceneSettings)

    def __post_init__(self) -> None:
        self._links = link_capsules(ArmCapsules(self.arm))
        self._robot_ns: int | None = None
        self._envelope_look: tuple[float, float] | None = None
        self._names = tuple(j.name for j in self.arm.config.joints)
        self._override: SpeedOverride | None = None
        self._last_tf_ns: int | None = None
        self._static_ns: int | None = None
        self._boxes_sent = False
        self._parts: dict[str, set[str]] = {}  # the part ids drawn, per source

    def step(self, stream: str, msg: Message) -> list[SceneOut]:
        """What ``msg`` on the cell stream ``stream`` adds to the scene."""
        out = self._static(msg.stamp_ns)
        if isinstance(msg, SpeedOverride) and stream == "safety/speed_override":
            self._override = msg
        elif isinstance(msg, JointState) and stream == "robot/joint_state":
            out += self._arm(msg)
        elif isinstance(msg, Skeletons) and stream in ("human/skeletons", "sim/truth/skeletons"):
            truth = stream.startswith("sim/")
            ents = people_entities(
                msg, "truth" if truth else "people", self.settings.person_lifetime_s
            )
            out.append(
                SceneOut(
                    "scene/truth" if truth else "scene/entities",
                    SceneUpdate(entities=ents),
                    msg.stamp_ns,
                )
            )
        elif isinstance(msg, ArParts | RealParts):
            out.append(self._parts_update(msg))
        return out

    def _static(self, stamp_ns: int) -> list[SceneOut]:
        out: list[SceneOut] = []
        due = (
            self._static_ns is None
            or stamp_ns - self._static_ns >= self.settings.static_period_s * 1e9
        )
        if due and self.cameras:
            self._static_ns = stamp_ns
            tfs = [
                _transform(stamp_ns, parent, child, t)
                for child, (parent, t) in self.cameras.items()
            ]
            out.append(SceneOut("scene/transforms", FrameTransforms(transforms=tfs), stamp_ns))
        if not self._boxes_sent and self.settings.boxes:
            self._boxes_sent = True
            ents = [
                box_entity(
                    f"fixed/{b.name}",
                    stamp_ns,
                    "base",
                    np.asarray(b.center_m),
                    np.asarray(b.size_m),
                    b.rgba,
                )
                for b in self.settings.boxes
            ]
            out.append(SceneOut("scene/entities", SceneUpdate(entities=ents), stamp_ns))
        return out

    def _arm(self, msg: JointState) -> list[SceneOut]:
        last = self._last_tf_ns
        if last is not None and 0 <= msg.stamp_ns - last < 1e9 / self.settings.transforms_hz:
            return []
        if sorted(msg.names) != sorted(self._names):
            return []  # not this arm's joints
        self._last_tf_ns = msg.stamp_ns
        q = np.array([msg.position_rad[msg.names.index(n)] for n in self._names])
        frames = self.arm.fk_all(q)
        tfs = [
            _transform(msg.stamp_ns, "base", name, t)
            for name, t in frames.items()
            if name != "base"
        ]
        out = [SceneOut("scene/transforms", FrameTransforms(transforms=tfs), msg.stamp_ns)]
        ents = self._robot_entities(msg.stamp_ns)
        if ents:
            out.append(SceneOut("scene/entities", SceneUpdate(entities=ents), msg.stamp_ns))
        return out

    def _robot_entities(self, stamp_ns: int) -> list[Any]:
        """The robot's capsules and its envelope, each link's in its own frame and
        locked to it (they move with the transforms): drawn again only when the
        envelope's size or colour changes (1 cm, a tenth of the override) or every
        ``static_period_s`` (a viewer that joins late)."""
        ov = self._override
        sp = None if ov is None else ov.protective_distance_m
        look = None if sp is None or ov is None else (round(sp, 2), round(ov.scale, 1))
        resend = (
            self._robot_ns is None
            or stamp_ns - self._robot_ns >= self.settings.static_period_s * 1e9
        )
        if not resend and look == self._envelope_look:
            return []
        ents = []
        if resend:
            self._robot_ns = stamp_ns
            ents += [
                capsule_entity(f"robot/{f}", stamp_ns, f, caps, ROBOT_RGBA, frame_locked=True)
                for f, caps in self._links.items()
            ]
        if look is not None and ov is not None and sp is not None:
            ents += [
                capsule_entity(
                    f"envelope/{f}", stamp_ns, f, [(a, b, r + sp) for a, b, r in caps],
                    envelope_rgba(ov.scale), frame_locked=True,
                )
                for f, caps in self._links.items()
            ]  # fmt: skip
        self._envelope_look = look
        return ents

    def _parts_update(self, msg: ArParts | RealParts) -> SceneOut:
        source = "virtual" if isinstance(msg, ArParts) else f"real/{msg.camera}"
        pairs = parts_entities(msg, msg.stamp_ns)
        ents = [e for _, e in pairs]
        now = {i for i, _ in pairs}
        gone = self._parts.get(source, set()) - now
        self._parts[source] = now
        deletions = [
            SceneEntityDeletion(
                timestamp=timestamp(msg.stamp_ns), type=SceneEntityDeletionType.MatchingId, id=i
            )
            for i in sorted(gone)
        ]
        return SceneOut(
            "scene/entities", SceneUpdate(deletions=deletions, entities=ents), msg.stamp_ns
        )
