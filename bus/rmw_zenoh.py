"""ROS 2's wire format on zenoh, as rmw_zenoh writes it: the pure part of the ROS 2
bridge (issue 30), built on the ecosystem's own libraries: CDR and the message
definitions and type hashes from ``rosbags`` (``pip install 'hricell[ros2]'``), the
attachment from zenoh's own serializer (``zenoh.ext``).

- A topic's data key expression is ``<domain_id>/<topic>/<type>/<type_hash>``: the
  topic without its leading ``/``, the type in its DDS-mangled form
  (``sensor_msgs::msg::dds_::JointState_``), the hash as REP 2011's ``RIHS01_<sha256>``.
- The payload is the message's CDR (little-endian, with its 4-byte encapsulation
  header).
- Each sample's attachment is ``int64 sequence_number``, ``int64 source_timestamp``
  (ns) and the publisher's 16-byte gid, in zenoh-ext's serialization (little-endian
  integers, the gid as a length-prefixed byte sequence).

Not here yet: the liveliness tokens (``@ros2_lv/...``) that make a topic discoverable
by ROS 2 tools, whose QoS part needs checking against a current rmw_zenoh.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Any

import zenoh.ext

from bus.messages import JointState, SpeedOverride

__all__ = [
    "Attachment",
    "RosWire",
    "dds_type_name",
    "topic_keyexpr",
]


def dds_type_name(ros_type: str) -> str:
    """``sensor_msgs/msg/JointState`` -> ``sensor_msgs::msg::dds_::JointState_``.

    Raises:
        ValueError: Not a ``package/msg/Type`` name.
    """
    parts = ros_type.split("/")
    if len(parts) != 3 or parts[1] != "msg" or not all(parts):
        raise ValueError(f"ROS type {ros_type!r}: expected package/msg/Type")
    return f"{parts[0]}::msg::dds_::{parts[2]}_"


def topic_keyexpr(domain_id: int, topic: str, ros_type: str, type_hash: str) -> str:
    """The zenoh key expression of ``topic``'s samples (module docstring).

    Raises:
        ValueError: A domain outside [0, 232], or a topic that is not absolute.
    """
    if not 0 <= domain_id <= 232:
        raise ValueError(f"domain_id = {domain_id}: must be in [0, 232]")
    if not topic.startswith("/") or topic.endswith("/") or "//" in topic:
        raise ValueError(f"topic {topic!r}: must be an absolute ROS name (/ns/name)")
    return f"{domain_id}/{topic[1:]}/{dds_type_name(ros_type)}/{type_hash}"


@dataclass(frozen=True)
class Attachment:
    """rmw_zenoh's per-sample attachment.

    Attributes:
        sequence_number: The publisher's count, from 1.
        source_timestamp_ns: When it was published, ns since the epoch.
        source_gid: The publisher's 16-byte id.
    """

    sequence_number: int
    source_timestamp_ns: int
    source_gid: bytes

    def __post_init__(self) -> None:
        if len(self.source_gid) != 16:
            raise ValueError(f"source_gid: {len(self.source_gid)} bytes, must be 16")

    def encode(self) -> bytes:
        """The attachment's bytes (zenoh-ext serialization)."""
        z = zenoh.ext.z_serialize(
            (
                zenoh.ext.Int64(self.sequence_number),
                zenoh.ext.Int64(self.source_timestamp_ns),
                self.source_gid,
            )
        )
        return bytes(z.to_bytes())

    @classmethod
    def decode(cls, data: bytes) -> Attachment:
        """Parse an attachment.

        Raises:
            ValueError: Not an rmw_zenoh attachment.
        """
        try:
            seq, stamp, gid = zenoh.ext.z_deserialize(
                tuple[zenoh.ext.Int64, zenoh.ext.Int64, bytes], zenoh.ZBytes(data)
            )
        except zenoh.ext.ZDeserializeError as exc:
            raise ValueError(f"attachment: not int64, int64, gid ({exc})") from exc
        return cls(int(seq), int(stamp), bytes(gid))


@cache
def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


class RosWire:
    """CDR, type hashes and the conversions between hricell's messages and ROS 2's."""

    def __init__(self) -> None:
        self.store = _typestore()

    def type_hash(self, ros_type: str) -> str:
        """REP 2011's ``RIHS01_...`` hash of ``ros_type``."""
        return str(self.store.hash_rihs01(ros_type))

    def encode(self, ros_type: str, msg: Any) -> bytes:
        """``msg`` (a rosbags message object) as CDR."""
        return bytes(self.store.serialize_cdr(msg, ros_type))

    def decode(self, ros_type: str, data: bytes) -> Any:
        """CDR bytes as a rosbags message object.

        Raises:
            ValueError: Not a CDR ``ros_type``.
        """
        try:
            return self.store.deserialize_cdr(data, ros_type)
        except Exception as exc:  # rosbags raises several kinds on a bad buffer
            raise ValueError(f"{ros_type}: not its CDR ({type(exc).__name__}: {exc})") from exc

    # --- conversions ----------------------------------------------------------------------
    def _time(self, stamp_ns: int) -> Any:
        t = self.store.types["builtin_interfaces/msg/Time"]
        return t(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)

    def joint_state_to_ros(self, js: JointState) -> Any:
        """hricell ``JointState`` -> ``sensor_msgs/msg/JointState``."""
        import numpy as np

        t = self.store.types
        header = t["std_msgs/msg/Header"](stamp=self._time(js.stamp_ns), frame_id=js.frame_id)
        return t["sensor_msgs/msg/JointState"](
            header=header,
            name=list(js.names),
            position=np.array(js.position_rad, dtype=np.float64),
            velocity=np.array(js.velocity_rad_s, dtype=np.float64),
            effort=np.array(js.effort_nm, dtype=np.float64),
        )

    def joint_state_from_ros(self, msg: Any) -> JointState:
        """``sensor_msgs/msg/JointState`` -> hricell ``JointState`` (stamped with the
        ROS header's time).

        Raises:
            ValueError: Lengths that do not match, non-finite values (the message's own
                check).
        """
        stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        return JointState(
            stamp_ns=stamp,
            frame_id=str(msg.header.frame_id),
            names=tuple(str(n) for n in msg.name),
            position_rad=tuple(float(v) for v in msg.position),
            velocity_rad_s=tuple(float(v) for v in msg.velocity),
            effort_nm=tuple(float(v) for v in msg.effort),
        )

    def override_to_ros(self, ov: SpeedOverride) -> Any:
        """The speed override as ``std_msgs/msg/Float64`` (0 for a stop)."""
        return self.store.types["std_msgs/msg/Float64"](data=0.0 if ov.stop else float(ov.scale))
