"""``[services.<name>]`` of kind ``ros2_bridge``: the ROS 2 side of the cell, topic by
topic (docs/ros2.md)."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from bus.rmw_zenoh import Qos
from services.ros2_bridge.mappings import INBOUND, OUTBOUND, pair_of

__all__ = ["Ros2BridgeSettings", "Ros2Topic", "StaticTransform"]


class Ros2Topic(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One ROS 2 topic the bridge subscribes to or publishes.

    Attributes:
        topic: The absolute ROS topic (``/joint_states``).
        type: Its ROS type, ``package/msg/Type``.
        stream: The cell stream it maps to or from (``robot/joint_state``,
            ``camera/front/depth``); ``static_transforms`` for ``/tf_static`` from the
            bridge's own ``static_transforms``. Which pairs exist: ``mappings.INBOUND``
            and ``mappings.OUTBOUND`` (docs/ros2.md).
        reliability: ``reliable`` or ``best_effort``.
        durability: ``volatile`` or ``transient_local`` (``/tf_static``).
        depth: Keep-last depth (the publisher's cache for ``transient_local``).
        max_rate_hz: Outbound only: send at most this often (by the cell messages'
            stamps), for markers and ``/tf`` that ROS viewers need at a few tens of Hz,
            not at the joint state's 125 (each costs the bridge a fraction of a ms);
            ``None``: every message. Not for the speed override: a stop is never held.
        stamp: Inbound only: ``header`` (the ROS header's stamp, the default: latency
            and staleness are then measured from the sensor) or ``received`` (the
            bridge's clock on arrival, for a ROS driver that stamps zero or runs on
            another clock; it hides the driver's latency, docs/ros2.md).
    """

    topic: str
    type: str
    stream: str
    reliability: Literal["reliable", "best_effort"] = "reliable"
    durability: Literal["volatile", "transient_local"] = "volatile"
    depth: Annotated[int, msgspec.Meta(ge=1, le=1000)] = 10
    max_rate_hz: Annotated[float, msgspec.Meta(gt=0.0)] | None = None
    stamp: Literal["header", "received"] = "header"

    def __post_init__(self) -> None:
        if not self.topic.startswith("/") or self.topic.endswith("/") or "//" in self.topic:
            raise ValueError(f"topic {self.topic!r} must be an absolute ROS name (/ns/name)")
        if any(c in self.topic for c in "*$?#% "):
            raise ValueError(f"topic {self.topic!r} has a character a ROS name cannot hold")

    @property
    def qos(self) -> Qos:
        """Its QoS as rmw_zenoh's token writes it."""
        return Qos(self.reliability, self.durability, self.depth)


class StaticTransform(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One fixed transform of the cell (a camera's mounting), for ``/tf_static``.

    Attributes:
        parent: The parent frame (``base``).
        child: The child frame (``camera_front``).
        xyz_m: The child's origin in the parent frame, metres.
        quaternion_xyzw: Its orientation, a unit quaternion.
    """

    parent: str
    child: str
    xyz_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        n = sum(v * v for v in self.quaternion_xyzw) ** 0.5
        if not abs(n - 1.0) < 1e-3:
            raise ValueError(f"quaternion_xyzw {self.quaternion_xyzw} has norm {n:.4f}, not 1")
        if not self.parent or not self.child or self.parent == self.child:
            raise ValueError(f"transform {self.parent!r} -> {self.child!r}: two distinct frames")


class Ros2BridgeSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<name>]`` of kind ``ros2_bridge``.

    Attributes:
        domain_id: The ROS domain (``ROS_DOMAIN_ID``), 0-232.
        node_name: The bridge's ROS node name (``ros2 node list`` shows it).
        namespace: Its namespace (``/`` for none).
        subscribe: ROS topics into the cell.
        publish: Cell streams out to ROS.
        robot: Robot description (relative to the cell config) for the link frames on
            ``/tf`` and the capsule markers, and to keep only the arm's joints of an
            inbound joint state (a gripper's are dropped); "" for none of these.
        frame_prefix: Put before every frame name the bridge sends (``hricell_``, when
            the ROS side has frames of the same names: a ``robot_state_publisher``).
        static_transforms: The cell's fixed frames, for a ``static_transforms`` topic.
        override_deadline_s: An override this old (or none yet) is sent to ROS as 0:
            the bridge fails closed when the supervisor goes quiet.
        diagnostics_period_s: Period of the diagnostics published from the latest
            override and health summary (a change of level goes out at once).
        ros_identity: The identity (certificate name) ROS 2 nodes use in a secured
            cell: it may publish and discover in the domain, never in the cell's keys
            (not a service's name: the cell config refuses that).
    """

    domain_id: Annotated[int, msgspec.Meta(ge=0, le=232)] = 0
    node_name: str = "hricell_bridge"
    namespace: str = "/"
    subscribe: tuple[Ros2Topic, ...] = ()
    publish: tuple[Ros2Topic, ...] = ()
    robot: str = ""
    frame_prefix: str = ""
    static_transforms: tuple[StaticTransform, ...] = ()
    override_deadline_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.2
    diagnostics_period_s: Annotated[float, msgspec.Meta(gt=0.0)] = 1.0
    ros_identity: str = "ros2_nodes"

    def extra_identities(self) -> tuple[str, ...]:
        """The identities this service brings into a secured cell for others."""
        return (self.ros_identity,)

    def __post_init__(self) -> None:
        if not self.node_name.replace("_", "a").isalnum() or self.node_name[0].isdigit():
            raise ValueError(f"node_name {self.node_name!r}: letters, digits, '_'")
        if not self.namespace.startswith("/"):
            raise ValueError(f"namespace {self.namespace!r} must start with '/'")
        seen: set[str] = set()
        for direction, topics, table in (
            ("subscribe", self.subscribe, INBOUND),
            ("publish", self.publish, OUTBOUND),
        ):
            for i, t in enumerate(topics):
                where = f"{direction}[{i}]"
                if t.topic in seen:
                    raise ValueError(f"{where}: topic {t.topic} is mapped twice")
                seen.add(t.topic)
                pair = pair_of(direction, t.type, t.stream)
                if pair not in table:
                    options = ", ".join(f"{s} <-> {r}" for s, r in sorted(table))
                    raise ValueError(
                        f"{where}: {t.stream} <-> {t.type} is not a mapping the bridge "
                        f"has; {direction} offers: {options}"
                    )
                if t.max_rate_hz is not None and (
                    direction == "subscribe" or t.stream == "safety/speed_override"
                ):
                    raise ValueError(
                        f"{where}: max_rate_hz applies to published topics other than the "
                        "speed override's (a stop must never wait)"
                    )
                if direction == "publish" and t.stamp != "header":
                    raise ValueError(f"{where}: stamp applies to subscribed topics only")
                needs_robot = t.stream == "robot/joint_state" and direction == "publish"
                if needs_robot and not self.robot:
                    raise ValueError(f"{where}: {t.type} from the joint state needs `robot`")
