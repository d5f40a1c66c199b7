"""The bus on a real eclipse-zenoh 1.x session."""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, TypeVar

import zenoh

from bus.base_bus import BaseBus, MessageCallback, RawCallback, RawSample, Subscription
from bus.codec import encoding_for
from bus.config import BusConfig
from bus.errors import BusError
from bus.keys import Priority, stream_of
from bus.messages import Message

__all__ = ["ZenohBus", "zenoh_config"]

M = TypeVar("M", bound=Message)

_PRIORITY: dict[Priority, zenoh.Priority] = {
    "real_time": zenoh.Priority.REAL_TIME,
    "interactive": zenoh.Priority.INTERACTIVE_HIGH,
    "data": zenoh.Priority.DATA,
    "background": zenoh.Priority.BACKGROUND,
}


def zenoh_config(config: BusConfig) -> zenoh.Config:
    """Translate a :class:`BusConfig` into a ``zenoh.Config``."""
    zc = zenoh.Config()
    for path, value in config.zenoh_json5().items():
        zc.insert_json5(path, value)
    return zc


def _only_key(key_expr: str) -> str:
    """The one key a subscription to ``key_expr`` can deliver, "" for a wildcard.

    Taking it from here rather than from each sample saves converting the sample's
    key to text inside a zenoh callback (docs/bench.md, "The bus's Python per payload").
    """
    return "" if "*" in key_expr else str(zenoh.KeyExpr(key_expr))


class _ZenohSubscription:
    def __init__(self, sub: Any) -> None:
        self._sub = sub
        # A node's loop closes its subscriptions as it ends while the bus's own close()
        # may be closing them too (a command that stops its node and closes the bus at
        # once): zenoh's subscriber is borrowed while it undeclares, so a second
        # undeclare at the same time raised "Already borrowed" and aborted the process.
        self._lock = threading.Lock()

    def close(self) -> None:
        with self._lock:
            if self._sub is None:
                return
            try:
                self._sub.undeclare()
            except zenoh.ZError:
                pass  # the session is already closed
            self._sub = None


class ZenohBus(BaseBus):
    """A :class:`BaseBus` over one zenoh session.

    Publishers are declared once per key (cheaper than ``session.put``), with
    the priority of the key's stream: safety traffic is ``REAL_TIME``, and it and
    the interactive streams (joint states, skeletons, commands: small messages that
    someone acts on) are ``express``, sent at once rather than held for zenoh's
    batching (up to its 1 ms time limit); images are ``DATA`` and dropped rather than
    queued under congestion.

    Args:
        config: How to join the network.
        cell: The cell id.
        logger: Logger for bus events.

    Raises:
        BusError: The session could not be opened (bad endpoint, port in use).
    """

    def __init__(self, config: BusConfig, cell: str, logger: logging.Logger | None = None) -> None:
        super().__init__(cell, logger)
        self.config = config
        try:
            self.session = zenoh.open(zenoh_config(config))
        except zenoh.ZError as exc:
            raise BusError(f"cannot open zenoh session ({config.mode}): {exc}") from None
        self._publishers: dict[str, tuple[Any, str]] = {}
        self._subs: list[_ZenohSubscription] = []
        self._pub_lock = threading.Lock()
        self._use_lock = threading.Lock()
        self._closed = False

    def _declare_publisher(self, key: str, encoding: str) -> tuple[Any, str]:
        with self._pub_lock:
            entry = self._publishers.get(key)
            if entry is None:
                spec = stream_of(key)
                priority: Priority = spec.priority if spec else "data"
                pub = self.session.declare_publisher(
                    key,
                    encoding=zenoh.Encoding(encoding),
                    priority=_PRIORITY[priority],
                    express=priority in ("real_time", "interactive"),
                    congestion_control=zenoh.CongestionControl.DROP,
                )
                entry = self._publishers[key] = (pub, encoding)
        return entry

    def publish_raw(self, key: str, payload: bytes, encoding: str) -> None:
        """Publish ``payload`` on ``key`` with ``encoding``."""
        # Held while putting, so close() never undeclares a publisher in use (zenoh's
        # Python objects then raise "Already borrowed" and exit could hang).
        with self._use_lock:
            if self._closed:
                raise BusError(f"publish on {key} after the bus was closed")
            entry = self._publishers.get(key) or self._declare_publisher(key, encoding)
            if entry[1] == encoding:
                entry[0].put(payload)
            else:  # replay or a bridge publishing several schemas on one key
                entry[0].put(payload, encoding=zenoh.Encoding(encoding))

    def _refuse_large(self, key: str, size: int, schema: str, limit: int) -> None:
        """Count a payload of ``size`` bytes, over ``limit``, refused before it is copied."""
        self.rejects.reject(key, f"payload {size} B > {limit} B, the limit for {schema}")

    def subscribe_raw(self, key_expr: str, callback: RawCallback) -> Subscription:
        """Deliver every payload on keys matching ``key_expr`` (up to the size limit of
        the key's stream, :meth:`BusConfig.payload_limit_bytes`)."""
        if self._closed:
            raise BusError(f"subscribe to {key_expr} after the bus was closed")
        limits: dict[str, tuple[str, int]] = {}
        fixed = _only_key(key_expr)

        def on_sample(sample: zenoh.Sample) -> None:
            key = fixed or str(sample.key_expr)
            limit = limits.get(key)
            if limit is None:
                spec = stream_of(key)
                schema = spec.msg_type.SCHEMA if spec is not None else "*"
                limit = limits[key] = (schema, self.config.payload_limit_bytes(schema))
            payload = sample.payload
            if len(payload) > limit[1]:
                self._refuse_large(key, len(payload), *limit)
                return
            callback(RawSample(key, payload.to_bytes(), str(sample.encoding), time.time_ns()))

        sub = _ZenohSubscription(self.session.declare_subscriber(key_expr, on_sample))
        self._subs.append(sub)
        return sub

    def wait_connected(self, timeout_s: float, settle_s: float = 0.3) -> bool:
        """Wait until the session is linked to a router or peer, then ``settle_s`` more so
        the others' subscriptions reach it (a publication before that is not routed).

        Returns:
            True if a link came up within ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            routers, peers = self.peers()
            if routers or peers:
                time.sleep(settle_s)
                return True
            time.sleep(0.02)
        return False

    def subscribe(
        self, key_expr: str, msg_type: type[M], callback: MessageCallback[M]
    ) -> Subscription:
        """As :meth:`BaseBus.subscribe`, straight from the zenoh callback: a payload that
        carries the expected encoding skips the encoding's text (the common case), and
        one over the type's size limit (:meth:`BusConfig.payload_limit_bytes`) is
        refused and counted before it is copied or decoded."""
        if self._closed:
            raise BusError(f"subscribe to {key_expr} after the bus was closed")
        handle = self._typed_handler(msg_type, callback)
        expected = zenoh.Encoding(encoding_for(msg_type))
        schema = msg_type.SCHEMA
        limit = self.config.payload_limit_bytes(schema)
        fixed = _only_key(key_expr)

        def on_sample(sample: zenoh.Sample) -> None:
            key = fixed or str(sample.key_expr)
            payload = sample.payload
            if len(payload) > limit:
                self._refuse_large(key, len(payload), schema, limit)
                return
            enc = sample.encoding
            handle(key, payload.to_bytes(), "" if enc == expected else str(enc))

        sub = _ZenohSubscription(self.session.declare_subscriber(key_expr, on_sample))
        self._subs.append(sub)
        return sub

    def peers(self) -> tuple[int, int]:
        """How many (routers, peers) this session is connected to."""
        info = self.session.info
        return len(list(info.routers_zid())), len(list(info.peers_zid()))

    def close(self) -> None:
        """Undeclare subscribers and publishers, then close the session."""
        with self._use_lock:
            if self._closed:
                return
            self._closed = True
        for sub in self._subs:
            sub.close()
        with self._use_lock:
            for pub, _ in self._publishers.values():
                try:
                    pub.undeclare()
                except zenoh.ZError:
                    pass
            self._publishers.clear()
        self.session.close()
