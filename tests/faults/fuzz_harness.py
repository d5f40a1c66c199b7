"""Running a real service node on the in-memory bus and feeding it fuzzed payloads.

The node runs its own ``run`` loop on a thread, exactly as ``hricell run`` does
(subscriptions decoded by the bus's typed path, the per-key inbox, dispatch,
heartbeats), on a bus that notes every subscription the node makes. Each payload
is published raw; the bus tells whether it was rejected at decode or passed on,
and a wrapper round the node's handlers tells when it was handled, so every
payload is accounted for and a handler that raises is caught with the payload
that made it raise.
"""

from __future__ import annotations

import threading
import time
import traceback
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from bus import InMemoryBus, RawSample, Subscription
from bus.base_bus import MessageCallback, RawCallback
from bus.keys import stream_of
from bus.messages import Heartbeat, Message
from services.runtime import Node

from .fuzz_payloads import Payload

__all__ = ["Crash", "FuzzBus", "Harness"]


@dataclass(frozen=True)
class Crash:
    """A handler that raised: where, on what, and the traceback."""

    key: str
    payload: Payload | None
    error: str


class FuzzBus(InMemoryBus):
    """An in-memory bus that records subscriptions and which payload each delivery is."""

    def __init__(self, cell: str) -> None:
        super().__init__(cell)
        self.typed: list[tuple[str, type[Message]]] = []
        self.raw: list[str] = []
        self.direct: set[str] = set()  # key exprs whose callbacks do not go through the inbox
        self.current: Payload | None = None
        self.pending: dict[str, deque[Payload | None]] = {}
        self.crashes: list[Crash] = []
        self.passed: Counter[str] = Counter()
        self._in_typed = False

    def _delivered(self, key: str, direct: bool) -> None:
        self.passed[key] += 1
        if not direct:
            self.pending.setdefault(key, deque()).append(self.current)

    def subscribe(
        self, key_expr: str, msg_type: type[Any], callback: MessageCallback[Any]
    ) -> Subscription:
        self.typed.append((key_expr, msg_type))
        direct = key_expr in self.direct

        def counted(key: str, msg: Any) -> None:
            self._delivered(key, direct)
            try:
                callback(key, msg)
            except Exception:
                self.crashes.append(Crash(key, self.current, traceback.format_exc()))
                raise

        self._in_typed = True
        try:
            return super().subscribe(key_expr, msg_type, counted)
        finally:
            self._in_typed = False

    def subscribe_raw(self, key_expr: str, callback: RawCallback) -> Subscription:
        if self._in_typed:
            return super().subscribe_raw(key_expr, callback)
        self.raw.append(key_expr)
        direct = key_expr in self.direct

        def counted(sample: RawSample) -> None:
            self._delivered(sample.key, direct)
            callback(sample)

        return super().subscribe_raw(key_expr, counted)

    def watch(self, key_expr: str, msg_type: type[Any], callback: MessageCallback[Any]) -> None:
        """Subscribe for the test itself: not recorded as the node's."""
        self._in_typed = True
        try:
            InMemoryBus.subscribe(self, key_expr, msg_type, callback)
        finally:
            self._in_typed = False

    def send(self, key: str, payload: Payload) -> None:
        self.current = payload
        try:
            self.publish_raw(key, payload.data, payload.encoding)
        finally:
            self.current = None

    def idle(self) -> bool:
        return not any(self.pending.values())


@dataclass
class Harness:
    """A node running on a :class:`FuzzBus`, with its handlers wrapped.

    Args:
        node: The node (built on ``bus``).
        bus: Its bus.
        direct: Key expressions the node subscribes to outside its inbox (its own
            ``run``); their callbacks do the work, or queue it for ``idle``.
        idle: True when the node has done all queued work outside its inbox.
    """

    node: Node
    bus: FuzzBus
    idle: Callable[[], bool] = lambda: True
    sent: Counter[str] = field(default_factory=Counter)
    sent_kinds: Counter[str] = field(default_factory=Counter)
    accepted_kinds: dict[str, Counter[str]] = field(default_factory=dict)
    beats: list[Heartbeat] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def start(self) -> None:
        node, bus = self.node, self.bus
        for name in ("on_message", "on_raw"):
            setattr(node, name, self._wrap(getattr(node, name)))
        bus.watch(
            bus.key(f"health/{node.ctx.instance}"), Heartbeat, lambda _k, m: self.beats.append(m)
        )

        def run() -> None:
            try:
                node.run(self._stop)
            except BaseException:
                bus.crashes.append(Crash("<run loop>", None, traceback.format_exc()))

        self._thread = threading.Thread(target=run, daemon=True, name=f"fuzz-{node.ctx.kind}")
        self._thread.start()
        deadline = time.monotonic() + 20
        while not self.beats:
            assert time.monotonic() < deadline, f"{node.ctx.kind}: no heartbeat in 20 s"
            time.sleep(0.01)

    def _wrap(self, handler: Callable[..., Any]) -> Callable[..., Any]:
        bus = self.bus

        def wrapped(*args: Any) -> Any:
            key = args[0].key if isinstance(args[0], RawSample) else args[0]
            queue = bus.pending.get(key)
            payload = queue[0] if queue else None
            try:
                return list(handler(*args))
            except Exception:
                bus.crashes.append(Crash(key, payload, traceback.format_exc()))
                return []
            finally:
                if queue:
                    queue.popleft()

        return wrapped

    def send(self, key: str, payload: Payload, valid: bool = False) -> None:
        before = self.bus.passed[key]
        self.bus.send(key, payload)
        kind = "valid" if valid else payload.kind
        self.sent[key] += 1
        self.sent_kinds[kind] += 1
        if self.bus.passed[key] > before:
            self.accepted_kinds.setdefault(key, Counter())[kind] += 1

    def drain(self, timeout_s: float = 120.0) -> None:
        """Wait until every payload sent has been handled."""
        deadline = time.monotonic() + timeout_s
        while not (self.bus.idle() and self.idle()):
            if self._thread is not None and not self._thread.is_alive():
                raise AssertionError(f"{self.node.ctx.kind}: run loop ended: {self.bus.crashes}")
            if time.monotonic() > deadline:
                left = {k: len(q) for k, q in self.bus.pending.items() if q}
                raise AssertionError(f"{self.node.ctx.kind}: not drained in {timeout_s} s: {left}")
            time.sleep(0.001)

    def heartbeat_after(self, after_s: float = 0.0) -> Heartbeat:
        """The first heartbeat published at least ``after_s`` from now."""
        t = time.time_ns() + int(after_s * 1e9)
        deadline = time.monotonic() + 10 + after_s
        while True:
            fresh = [b for b in self.beats if b.stamp_ns >= t]
            if fresh:
                return fresh[0]
            assert time.monotonic() < deadline, f"{self.node.ctx.kind}: no heartbeat"
            time.sleep(0.01)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(30)
            assert not self._thread.is_alive(), f"{self.node.ctx.kind}: did not stop"


def concrete(key_expr: str) -> str:
    """A concrete key a subscriber to ``key_expr`` receives (wildcards filled in)."""
    chunks = []
    for c in key_expr.split("/"):
        chunks.append("fuzz" if c == "*" else c)
    key = "/".join(chunks)
    if key.endswith("/**"):
        return key[: -len("/**")] + "/robot/joint_state"
    return key


def type_of(key: str, declared: type[Message] | None) -> type[Message] | None:
    """The message type a key carries: the subscription's, else the stream table's."""
    if declared is not None:
        return declared
    spec = stream_of(key)
    return spec.msg_type if spec else None
