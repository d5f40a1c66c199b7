"""The ROS 2 bridge node: rmw_zenoh's wire format on the cell's own zenoh session.

The ROS side sees an ordinary ROS 2 node (``settings.node_name``): a node token and a
token per publisher and subscription under ``@ros2_lv/<domain>/...``, so ``ros2 node
list`` and ``ros2 topic list`` show it; samples on ``<domain>/<topic>/<type>/<hash>``
with rmw_zenoh's attachment. A ``transient_local`` topic (``/tf_static``) is served to
late joiners from a zenoh-ext advanced publisher's cache, as rmw_zenoh's own
publishers do.
"""

from __future__ import annotations

import hashlib
import time
from typing import Any

import zenoh
import zenoh.ext

from bus import BaseBus, RawSample, ZenohBus
from bus.errors import BusError
from bus.messages import Message
from bus.rmw_zenoh import (
    Attachment,
    LivelinessEntity,
    RosWire,
    dds_type_name,
    liveliness_keyexpr,
)
from kinematics import ArmModel, load_robot_config
from services.ros2_bridge.core import BridgeCore, BridgeInputError, RosOut
from services.ros2_bridge.settings import Ros2BridgeSettings, Ros2Topic
from services.runtime.node import Node, Outputs, ServiceContext

__all__ = ["Ros2BridgeNode"]

_RELIABILITY = {
    "reliable": zenoh.Reliability.RELIABLE,
    "best_effort": zenoh.Reliability.BEST_EFFORT,
}


class _RosPublisher:
    """One ROS publisher: the zenoh publisher, its discovery token, its attachment."""

    def __init__(self, session: Any, key: str, topic: Ros2Topic, token_key: str) -> None:
        if topic.durability == "transient_local":
            self.pub = zenoh.ext.declare_advanced_publisher(
                session,
                key,
                reliability=_RELIABILITY[topic.reliability],
                congestion_control=zenoh.CongestionControl.DROP,
                cache=zenoh.ext.CacheConfig(max_samples=topic.depth),
                # as rmw_zenoh's reliable transient-local publishers (a 500 ms sporadic
                # heartbeat); it also sequences the cache without zenoh's timestamping
                sample_miss_detection=zenoh.ext.MissDetectionConfig(
                    heartbeat=None, sporadic_heartbeat=0.5
                ),
                publisher_detection=True,
            )
        else:
            self.pub = session.declare_publisher(
                key,
                reliability=_RELIABILITY[topic.reliability],
                congestion_control=zenoh.CongestionControl.DROP,
            )
        self.token = session.liveliness().declare_token(token_key)
        # rmw_zenoh hashes the token with XXH3-128 for the gid; any 16 bytes unique to
        # the publisher serve (the gid only tells publishers apart).
        self.gid = hashlib.blake2b(token_key.encode(), digest_size=16).digest()
        self.seq = 0

    def put(self, payload: bytes) -> None:
        self.seq += 1
        att = Attachment(self.seq, time.time_ns(), self.gid).encode()
        self.pub.put(payload, attachment=att)

    def close(self) -> None:
        for obj in (self.token, self.pub):
            try:
                obj.undeclare()
            except zenoh.ZError:
                pass  # the session is already closed


class Ros2BridgeNode(Node):
    """Moves samples between ROS 2 topics and cell streams (:class:`BridgeCore`)."""

    tick_period_s = 0.02

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        super().__init__(ctx, bus)
        if not isinstance(bus, ZenohBus):
            raise BusError(
                "the ros2_bridge speaks zenoh: it needs a zenoh session, not a memory bus"
            )
        s: Ros2BridgeSettings = ctx.settings
        arm = ArmModel.from_config(load_robot_config(ctx.resolve(s.robot))) if s.robot else None
        self.core = BridgeCore(s, ctx.cell_id, RosWire(), arm)
        session = bus.session
        zid = str(session.zid())
        node = LivelinessEntity(s.domain_id, zid, 0, 0, "NN", "/", s.namespace, s.node_name)
        self._tokens = [session.liveliness().declare_token(liveliness_keyexpr(node))]
        self._pubs: list[_RosPublisher] = []
        for i, (t, key) in enumerate(zip(s.publish, self.core.publish_keyexprs(), strict=True)):
            e = self._entity(node, 1 + i, "MP", t)
            self._pubs.append(_RosPublisher(session, key, t, liveliness_keyexpr(e)))
        for j, t in enumerate(s.subscribe):
            e = self._entity(node, 1 + len(s.publish) + j, "MS", t)
            self._tokens.append(session.liveliness().declare_token(liveliness_keyexpr(e)))
        d = s.domain_id
        self._sub_index = {f"{d}/{t.topic[1:]}": j for j, t in enumerate(s.subscribe)}
        # ROS samples are converted and republished on zenoh's delivery thread, not
        # queued for the loop: the pass-through path skips a thread hand-off and never
        # waits behind the loop's markers (docs/bench.md, ros2_bridge).
        self._ros_subs = [
            bus.subscribe_raw(e, self._on_ros) for e in self.core.subscribe_keyexprs()
        ]

    def _entity(
        self, node: LivelinessEntity, eid: int, kind: str, t: Ros2Topic
    ) -> LivelinessEntity:
        return LivelinessEntity(
            node.domain_id,
            node.zid,
            node.node_id,
            eid,
            kind,  # type: ignore[arg-type]
            node.enclave,
            node.namespace,
            node.node,
            topic=t.topic,
            ros_type=dds_type_name(t.type),
            type_hash=self.core.type_hash(t.type),
            qos=t.qos,
        )

    def inputs(self) -> dict[str, type[Message]]:
        return self.core.cell_inputs()

    def _on_ros(self, sample: RawSample) -> None:
        index = self._sub_index.get(sample.key.rsplit("/", 2)[0])
        if index is None:  # a deeper topic under a subscribed one (/a/b under /a)
            self.bus.rejects.reject(sample.key, "not a subscribed topic's key")
            return
        try:
            key, msg = self.core.on_ros(index, sample.key, sample.payload, sample.received_ns)
        except BridgeInputError as exc:
            self.bus.rejects.reject(sample.key, exc.problem)
            return
        try:
            self.bus.publish(key, msg)
        except BusError:
            pass  # the bus is closing: the node is stopping

    def on_message(self, key: str, msg: Message) -> Outputs:
        self._send(self.core.on_cell(key, msg, time.time_ns()))
        return ()

    def on_tick(self, now_ns: int) -> Outputs:
        self._send(self.core.tick(now_ns))
        return ()

    def _send(self, outs: list[RosOut]) -> None:
        for o in outs:
            self._pubs[o.index].put(o.payload)

    def counts(self) -> dict[str, int]:
        return dict(self.core.counts)

    def close(self) -> None:
        for sub in self._ros_subs:
            sub.close()
        for p in self._pubs:
            p.close()
        for tok in self._tokens:
            try:
                tok.undeclare()
            except zenoh.ZError:
                pass
