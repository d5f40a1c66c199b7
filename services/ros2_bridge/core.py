"""The ROS 2 bridge's core: ROS samples in -> cell messages out, cell messages in ->
ROS samples out, with no I/O (the node moves the bytes).

What it guarantees:

- A ROS sample is taken only on a subscribed topic with the expected type and type
  hash (the key carries both); anything else, a payload that is not the type's CDR, or
  one that would make a bad hricell message is refused with a reason
  (:class:`BridgeInputError`), and the node counts it like any bad payload.
- The speed override goes out as it arrives, once per supervisor decision; when none
  has come for ``override_deadline_s``, 0 goes out at every tick instead (the bridge
  fails closed: a ROS arm following it stops). A ROS driver must still stop on its
  own when the bridge falls silent (docs/ros2.md).
- Diagnostics go out every ``diagnostics_period_s`` and at once when the level changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from bus.errors import HricellError
from bus.keys import stream_key, stream_of
from bus.messages import HealthSummary, JointState, Message, Skeletons, SpeedOverride
from bus.rmw_zenoh import RosWire, dds_type_name, topic_keyexpr
from kinematics import ArmCapsules, ArmModel
from services.ros2_bridge.convert import RosConverter
from services.ros2_bridge.mappings import pair_of
from services.ros2_bridge.settings import Ros2BridgeSettings, Ros2Topic

__all__ = ["BridgeCore", "BridgeInputError", "RosOut"]


class BridgeInputError(HricellError):
    """A ROS sample the bridge refuses.

    Attributes:
        key: The sample's key expression.
        problem: What is wrong.
    """

    def __init__(self, key: str, problem: str) -> None:
        self.key, self.problem = key, problem
        super().__init__(f"{key}: {problem}")


@dataclass(frozen=True)
class RosOut:
    """One sample for ROS: ``payload`` (CDR) on the ``index``-th ``publish`` topic."""

    index: int
    payload: bytes


class BridgeCore:
    """The bridge's state: the latest override and health, the conversions.

    Args:
        settings: The bridge's settings.
        cell_id: The cell (for the cell streams' keys).
        wire: CDR and type hashes.
        arm: The arm model, if ``settings.robot`` names one.
    """

    def __init__(
        self, settings: Ros2BridgeSettings, cell_id: str, wire: RosWire, arm: ArmModel | None
    ) -> None:
        self.settings = settings
        self.cell_id = cell_id
        self.wire = wire
        self.conv = RosConverter(wire.store, settings.frame_prefix)
        self.arm = arm
        self.capsules = ArmCapsules(arm) if arm is not None else None
        self._joint_names: tuple[str, ...] = tuple(j.name for j in arm.config.joints) if arm else ()
        self._hash = {
            t.type: wire.type_hash(t.type) for t in (*settings.subscribe, *settings.publish)
        }
        # per subscribed topic, what its samples are checked and sent by, worked out once
        # (the pass-through path runs it at every sample): the DDS type, the type hash,
        # the stream pattern, the cell key
        self._inbound = [
            (
                dds_type_name(t.type),
                self._hash[t.type],
                pair_of("subscribe", t.type, t.stream)[0],
                stream_key(cell_id, t.stream),
            )
            for t in settings.subscribe
        ]
        self._override: SpeedOverride | None = None
        self._override_at_ns: int | None = None
        self._health: HealthSummary | None = None
        self._diag_level: int | None = None
        self._next_diag_ns = 0
        self._static_sent = False
        self._sent_ns: dict[int, int] = {}  # a rate-limited topic's last message stamp
        self.counts: dict[str, int] = {"ros_in": 0, "ros_out": 0, "stale_override_zeros": 0}
        # the publish topics each cell stream feeds
        self._feeds: dict[str, list[tuple[int, Ros2Topic]]] = {}
        for i, t in enumerate(settings.publish):
            if t.stream != "static_transforms":
                self._feeds.setdefault(stream_key(cell_id, t.stream), []).append((i, t))
        self._diag_index = [
            i for i, t in enumerate(settings.publish) if t.type.startswith("diagnostic_msgs/")
        ]
        self._float_index = [
            i for i, t in enumerate(settings.publish) if t.type == "std_msgs/msg/Float64"
        ]

    # --- keys -------------------------------------------------------------------------
    def subscribe_keyexprs(self) -> list[str]:
        """Per ``subscribe`` topic, the key expression to listen on: any type and hash,
        so a publisher of the wrong type is seen and refused, not silently missed."""
        d = self.settings.domain_id
        return [f"{d}/{t.topic[1:]}/*/*" for t in self.settings.subscribe]

    def publish_keyexprs(self) -> list[str]:
        """Per ``publish`` topic, the key its samples go on."""
        d = self.settings.domain_id
        return [
            topic_keyexpr(d, t.topic, t.type, self._hash[t.type]) for t in self.settings.publish
        ]

    def type_hash(self, ros_type: str) -> str:
        """``RIHS01_...`` of one of the mapped types."""
        return self._hash[ros_type]

    def cell_inputs(self) -> dict[str, type[Message]]:
        """The cell streams the bridge listens to, by key."""
        types: dict[str, type[Message]] = {}
        for key in self._feeds:
            spec = stream_of(key)
            assert spec is not None  # the settings accept cell streams only
            types[key] = spec.msg_type
        if self._diag_index:
            types[stream_key(self.cell_id, "monitor/health")] = HealthSummary
        return types

    # --- ROS -> cell ------------------------------------------------------------------
    # Reads only what the constructor set (and counts ``ros_in``): the node calls it on
    # zenoh's delivery thread while the loop thread runs the rest.
    def on_ros(self, index: int, key: str, payload: bytes, received_ns: int) -> tuple[str, Message]:
        """A sample on the ``index``-th ``subscribe`` topic, as ``(cell key, message)``.

        Raises:
            BridgeInputError: Wrong type or hash, not its CDR, a bad message.
        """
        t = self.settings.subscribe[index]
        want_type, want_hash, pattern, out_key = self._inbound[index]
        parts = key.rsplit("/", 2)
        if len(parts) != 3 or parts[1] != want_type:
            got = parts[1] if len(parts) == 3 else "?"
            raise BridgeInputError(key, f"type {got}, expected {want_type} ({t.topic})")
        if parts[2] != want_hash:
            raise BridgeInputError(
                key, f"type hash {parts[2]}, expected {want_hash}: another {t.type} definition"
            )
        try:
            ros = self.wire.decode(t.type, payload)
            stamp = received_ns if t.stamp == "received" else None
            msg: Message
            if pattern == "robot/joint_state":
                msg = self.conv.joint_state_from_ros(ros, stamp, self._joint_names)
            elif pattern == "camera/{camera}/camera_info":
                msg = self.conv.camera_info_from_ros(ros, stamp)
            else:
                msg = self.conv.image_from_ros(ros, stamp, depth=pattern.endswith("/depth"))
        except (ValueError, TypeError, AttributeError) as exc:
            raise BridgeInputError(key, str(exc)) from None
        self.counts["ros_in"] += 1
        return out_key, msg

    # --- cell -> ROS ------------------------------------------------------------------
    def on_cell(self, key: str, msg: Message, now_ns: int) -> list[RosOut]:
        """A cell message, as the ROS samples it makes."""
        out: list[RosOut] = []
        if isinstance(msg, HealthSummary):
            self._health = msg
            return out
        if isinstance(msg, SpeedOverride):
            self._override, self._override_at_ns = msg, now_ns
        for i, t in self._feeds.get(key, ()):
            if t.max_rate_hz is not None:
                last = self._sent_ns.get(i)
                if last is not None and 0 <= msg.stamp_ns - last < 1e9 / t.max_rate_hz:
                    continue
                self._sent_ns[i] = msg.stamp_ns
            ros = self._convert(t, msg)
            if ros is not None:
                out.append(RosOut(i, self.wire.encode(t.type, ros)))
        out += self._maybe_diagnostics(now_ns)
        self.counts["ros_out"] += len(out)
        return out

    def _convert(self, t: Ros2Topic, msg: Message) -> Any:
        c = self.conv
        if t.type == "std_msgs/msg/Float64":
            assert isinstance(msg, SpeedOverride)
            return c.override_to_ros(msg)
        if t.type.startswith("diagnostic_msgs/"):
            return None  # on its own period (_maybe_diagnostics)
        if isinstance(msg, Skeletons):
            return c.skeletons_to_markers(msg)
        if isinstance(msg, JointState):
            assert self.arm is not None and self.capsules is not None
            order = [msg.names.index(n) for n in self._joint_names if n in msg.names]
            if len(order) != len(self._joint_names):
                return None  # not this arm's joints: nothing to draw
            q = np.array([msg.position_rad[k] for k in order])
            base = "base"  # the arm model's root frame (kinematics.model)
            if t.type == "tf2_msgs/msg/TFMessage":
                return c.frames_to_tf(msg.stamp_ns, base, self.arm.fk_all(q))
            return c.capsules_to_markers(msg.stamp_ns, base, self.capsules.at(q))
        return None

    def _stale(self, now_ns: int) -> bool:
        at = self._override_at_ns
        return at is None or now_ns - at > self.settings.override_deadline_s * 1e9

    def _maybe_diagnostics(self, now_ns: int) -> list[RosOut]:
        if not self._diag_index:
            return []
        stale = self._stale(now_ns)
        # the level first: the array is built only when it goes out (this runs at every
        # override, and building the array is most of the cost)
        level = self.conv.safety_level(self._override, stale)
        if now_ns < self._next_diag_ns and level == self._diag_level:
            return []
        array = self.conv.diagnostics(now_ns, self._override, stale, self._health)
        self._diag_level = level
        self._next_diag_ns = now_ns + int(self.settings.diagnostics_period_s * 1e9)
        t = "diagnostic_msgs/msg/DiagnosticArray"
        return [RosOut(i, self.wire.encode(t, array)) for i in self._diag_index]

    def tick(self, now_ns: int) -> list[RosOut]:
        """Periodic output: ``/tf_static`` once, 0 on the override topics while the
        override is stale, the diagnostics on their period."""
        out: list[RosOut] = []
        if not self._static_sent:
            self._static_sent = True
            out += self._static(now_ns)
        if self._stale(now_ns) and self._float_index:
            zero = self.wire.encode("std_msgs/msg/Float64", self.conv.override_to_ros(None))
            out += [RosOut(i, zero) for i in self._float_index]
            self.counts["stale_override_zeros"] += 1
        out += self._maybe_diagnostics(now_ns)
        self.counts["ros_out"] += len(out)
        return out

    def _static(self, now_ns: int) -> list[RosOut]:
        idx = [i for i, t in enumerate(self.settings.publish) if t.stream == "static_transforms"]
        if not idx:
            return []
        c = self.conv
        tfs = [
            c.transform_stamped(now_ns, s.parent, s.child, s.xyz_m, s.quaternion_xyzw, False)
            for s in self.settings.static_transforms
        ]
        payload = self.wire.encode("tf2_msgs/msg/TFMessage", c.tf_message(tfs))
        return [RosOut(i, payload) for i in idx]
