"""An in-memory bus with the zenoh bus's interface, for unit tests of service nodes.

Delivery is synchronous (the subscriber callback runs inside ``publish``) so
tests are deterministic; payloads go through the same codec as on the wire.
"""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from bus.base_bus import BaseBus, RawCallback, RawSample, Subscription
from bus.errors import BusError

__all__ = ["InMemoryBus"]


#: A subscription: its key expression, its callback, and the one key it delivers under
#: ("" for a wildcard one).
_Entry = tuple[zenoh.KeyExpr, RawCallback, str]


class _MemorySubscription:
    def __init__(self, bus: InMemoryBus, entry: _Entry) -> None:
        self._bus = bus
        self._entry: _Entry | None = entry

    def close(self) -> None:
        if self._entry is not None:
            self._bus._remove(self._entry)
            self._entry = None


class InMemoryBus(BaseBus):
    """A process-local bus. Several nodes can share one instance.

    Args:
        cell: The cell id.
        logger: Logger for rejected payloads.
    """

    def __init__(self, cell: str = "test", logger: logging.Logger | None = None) -> None:
        super().__init__(cell, logger)
        self._subs: list[_Entry] = []
        self._sub_lock = threading.Lock()
        self._closed = False
        #: Every raw sample published, in order (tests inspect it).
        self.published: list[RawSample] = []

    def publish_raw(self, key: str, payload: bytes, encoding: str) -> None:
        """Deliver ``payload`` to every matching subscriber, synchronously.

        As on the zenoh bus, a put on a wildcard key (``hricell/c1/robot/*``) reaches
        every subscriber whose key expression it intersects: one subscribed to a plain
        key receives it under that key, one subscribed with a wildcard under the key
        as it was published.

        Raises:
            zenoh.ZError: ``key`` is no valid key expression (an empty chunk, ``#``).
        """
        if self._closed:
            raise BusError(f"publish on {key} after the bus was closed")
        sample = RawSample(key=key, payload=payload, encoding=encoding, received_ns=time.time_ns())
        self.published.append(sample)
        ke = zenoh.KeyExpr(key)
        with self._sub_lock:
            targets = [(cb, only) for expr, cb, only in self._subs if expr.intersects(ke)]
        for cb, only in targets:
            if only and only != key:
                cb(RawSample(only, payload, encoding, sample.received_ns))
            else:
                cb(sample)

    def subscribe_raw(self, key_expr: str, callback: RawCallback) -> Subscription:
        """Register ``callback`` for keys matching ``key_expr``."""
        ke = zenoh.KeyExpr(key_expr)
        entry = (ke, callback, "" if "*" in key_expr else str(ke))
        with self._sub_lock:
            self._subs.append(entry)
        return _MemorySubscription(self, entry)

    def _remove(self, entry: _Entry) -> None:
        with self._sub_lock:
            if entry in self._subs:
                self._subs.remove(entry)

    def close(self) -> None:
        """Drop all subscriptions."""
        self._closed = True
        with self._sub_lock:
            self._subs.clear()
