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

- Discovery is by liveliness tokens (:func:`liveliness_keyexpr`):
  ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP|MS>/<enclave>/<namespace>/
  <node>[/<topic>/<type>/<type_hash>/<qos>]``, every name with its ``/`` written as
  ``%`` and the QoS as rmw_zenoh's ``qos_to_keyexpr`` writes it (:class:`Qos`):
  ``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:
  <liveliness>,<lease s>,<ns>``, each field empty where it equals rmw_zenoh's default
  (reliable, volatile, keep-last 42, infinite durations, automatic liveliness).

The formats are rmw_zenoh's (``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp``,
``qos.cpp``, ``attachment_helpers.cpp``, as of its 2025 releases for Jazzy and Kilted).
The conversions between hricell's messages and ROS 2's are the bridge's
(``services/ros2_bridge/convert.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Any, Literal

import zenoh.ext

from bus.errors import BusError

__all__ = [
    "ADMIN_SPACE",
    "Attachment",
    "LivelinessEntity",
    "Qos",
    "RosWire",
    "dds_type_name",
    "liveliness_keyexpr",
    "parse_liveliness",
    "topic_keyexpr",
]

#: The key space of rmw_zenoh's discovery tokens.
ADMIN_SPACE = "@ros2_lv"

#: rmw_zenoh's entity kinds in a token: node, publisher, subscription.
EntityKind = Literal["NN", "MP", "MS", "SS", "SC"]

# rmw's QoS enums (rmw/types.h): the numbers rmw_zenoh writes into a token.
_RELIABILITY = {"reliable": 1, "best_effort": 2}
_DURABILITY = {"transient_local": 1, "volatile": 2}
_DEFAULT_DEPTH = 42  # rmw_zenoh's default (qos.cpp)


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


def _mangle(name: str) -> str:
    return name.replace("/", "%")


def _demangle(part: str) -> str:
    return part.replace("%", "/")


@dataclass(frozen=True)
class Qos:
    """The QoS of a ROS 2 topic end, as far as rmw_zenoh's token carries it (keep-last
    history, infinite deadline, lifespan and lease, automatic liveliness).

    Attributes:
        reliability: ``reliable`` or ``best_effort``.
        durability: ``volatile``, or ``transient_local`` (late joiners get the last
            ``depth`` samples: ``/tf_static``).
        depth: Keep-last history depth, >= 1.
    """

    reliability: Literal["reliable", "best_effort"] = "reliable"
    durability: Literal["volatile", "transient_local"] = "volatile"
    depth: int = 10

    def __post_init__(self) -> None:
        if self.reliability not in _RELIABILITY:
            raise ValueError(f"reliability {self.reliability!r}: one of {sorted(_RELIABILITY)}")
        if self.durability not in _DURABILITY:
            raise ValueError(f"durability {self.durability!r}: one of {sorted(_DURABILITY)}")
        if self.depth < 1:
            raise ValueError(f"depth = {self.depth}: must be >= 1")

    def keyexpr(self) -> str:
        """The token's QoS part (module docstring)."""
        rel = "" if self.reliability == "reliable" else str(_RELIABILITY[self.reliability])
        dur = "" if self.durability == "volatile" else str(_DURABILITY[self.durability])
        depth = "" if self.depth == _DEFAULT_DEPTH else str(self.depth)
        return f"{rel}:{dur}:,{depth}:,:,:,,"

    @classmethod
    def parse(cls, part: str) -> Qos:
        """The QoS of a token's part (other history and liveliness fields are ignored).

        Raises:
            ValueError: Not rmw_zenoh's six ``:``-separated fields.
        """
        fields = part.split(":")
        if len(fields) < 6 or len(fields[2].split(",")) < 2:
            raise ValueError(f"QoS {part!r}: expected rmw_zenoh's six ':'-separated fields")
        by_number = {
            "reliability": {str(v): k for k, v in _RELIABILITY.items()},
            "durability": {str(v): k for k, v in _DURABILITY.items()},
        }
        try:
            rel = by_number["reliability"][fields[0]] if fields[0] else "reliable"
            dur = by_number["durability"][fields[1]] if fields[1] else "volatile"
            depth_s = fields[2].split(",")[1]
            depth = int(depth_s) if depth_s else _DEFAULT_DEPTH
        except (KeyError, ValueError) as exc:
            raise ValueError(f"QoS {part!r}: field {exc} is not one rmw_zenoh writes") from None
        return cls(rel, dur, depth)  # type: ignore[arg-type]


@dataclass(frozen=True)
class LivelinessEntity:
    """What one discovery token says.

    Attributes:
        domain_id: The ROS domain.
        zid: The zenoh session's id (hex).
        node_id: The node's number in its session.
        entity_id: The entity's number (the node's own for ``NN``).
        kind: ``NN`` node, ``MP`` publisher, ``MS`` subscription (``SS``/``SC``:
            services, which the bridge does not offer).
        enclave: The security enclave (``/`` by default).
        namespace: The node's namespace (``/`` for none).
        node: The node's name.
        topic: The topic (absolute), for a publisher or subscription.
        ros_type: Its type as the token writes it (DDS-mangled).
        type_hash: ``RIHS01_...``.
        qos: Its QoS.
    """

    domain_id: int
    zid: str
    node_id: int
    entity_id: int
    kind: EntityKind
    enclave: str
    namespace: str
    node: str
    topic: str = ""
    ros_type: str = ""
    type_hash: str = ""
    qos: Qos | None = None


def liveliness_keyexpr(e: LivelinessEntity) -> str:
    """The token's key expression (module docstring).

    Raises:
        ValueError: A topic entity without topic, type, hash or QoS, or a node entity
            with them.
    """
    base = (
        f"{ADMIN_SPACE}/{e.domain_id}/{e.zid}/{e.node_id}/{e.entity_id}/{e.kind}/"
        f"{_mangle(e.enclave)}/{_mangle(e.namespace)}/{_mangle(e.node)}"
    )
    if e.kind == "NN":
        if e.topic:
            raise ValueError(f"node token for {e.node!r} with a topic {e.topic!r}")
        return base
    if not (e.topic and e.ros_type and e.type_hash and e.qos):
        raise ValueError(f"{e.kind} token for {e.node!r}: needs topic, type, hash and QoS")
    return (
        f"{base}/{_mangle(e.topic)}/{_mangle(e.ros_type)}/{_mangle(e.type_hash)}/{e.qos.keyexpr()}"
    )


def parse_liveliness(key: str) -> LivelinessEntity:
    """A discovery token's key expression read back.

    Raises:
        ValueError: Not an rmw_zenoh token (too few or empty parts, another admin space,
            an unknown entity kind, a bad QoS).
    """
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != ADMIN_SPACE or not all(parts):
        raise ValueError(f"liveliness token {key!r}: not @ros2_lv/<domain>/.../<node>")
    kind = parts[5]
    if kind not in ("NN", "MP", "MS", "SS", "SC"):
        raise ValueError(f"liveliness token {key!r}: entity {kind!r} not NN, MP, MS, SS, SC")
    try:
        domain, nid, eid = int(parts[1]), int(parts[3]), int(parts[4])
    except ValueError:
        raise ValueError(f"liveliness token {key!r}: domain and ids must be numbers") from None
    common = dict(
        domain_id=domain,
        zid=parts[2],
        node_id=nid,
        entity_id=eid,
        kind=kind,
        enclave=_demangle(parts[6]),
        namespace=_demangle(parts[7]),
        node=_demangle(parts[8]),
    )
    if kind == "NN":
        return LivelinessEntity(**common)  # type: ignore[arg-type]
    if len(parts) < 13:
        raise ValueError(f"liveliness token {key!r}: a {kind} token needs topic, type, hash, QoS")
    return LivelinessEntity(
        **common,  # type: ignore[arg-type]
        topic=_demangle(parts[9]),
        ros_type=_demangle(parts[10]),
        type_hash=_demangle(parts[11]),
        qos=Qos.parse(parts[12]),
    )


@cache
def _typestore() -> Any:
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise BusError(
            "ROS 2 messages need rosbags, which is not installed: pip install 'hricell[ros2]'"
        ) from None
    # Jazzy's definitions; Kilted's hash the same for every type the bridge maps
    return get_typestore(Stores.ROS2_JAZZY)


class RosWire:
    """CDR and type hashes from rosbags (its typestore for ROS 2 Jazzy's definitions).

    Raises:
        BusError: rosbags is not installed.
    """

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
