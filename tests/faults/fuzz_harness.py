"""Running a real service node on the in-memory bus and feeding it fuzzed payloads.

The node runs its own ``run`` loop on a thread, exactly as ``hricell run`` does
(subscriptions decoded by the bus's typed path, the per-key inbox, dispatch,
heartbeats), on a bus that notes every subscription the node makes. Each payload
is published raw; the bus tells whether it was rejected at decode or passed on,
and a wrapper round the node's handlers tells when it was handled, so every
payload is accounted for and a handler that raises is caught with the payload
that made it raise.

Payloads also go out on odd keys that match a subscription (:func:`odd_keys`): the
in-memory bus delivers them as zenoh does (a put on ``hricell/c/*/joint_state`` reaches a
subscriber of ``hricell/c/robot/joint_state`` under its own key, and one of
``hricell/c/commands/*`` under ``hricell/c/*/joint_state``), and keys zenoh refuses (an
empty chunk) are refused by the bus too. Every delivery and every rejection is attributed to
the subscription that received it, and every key the node publishes on, and every
input on a wildcard key that made it publish, is noted as a violation.
"""

from __future__ import annotations

import os
import threading
import time
import traceback
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import msgspec
import zenoh

from bus import InMemoryBus, RawSample, Subscription
from bus.base_bus import MessageCallback, RawCallback
from bus.keys import stream_of
from bus.messages import Heartbeat, Message
from bus.rejects import reason_class
from services.runtime import Node

from .fuzz_payloads import Payload

__all__ = [
    "Crash",
    "FuzzBus",
    "Harness",
    "KeyStats",
    "concrete",
    "distinct_keys",
    "odd_keys",
    "type_of",
    "wild",
]


@dataclass(frozen=True)
class Crash:
    """A handler that raised: where, on what, and the traceback."""

    key: str
    payload: Payload | None
    error: str


def wild(key: str) -> bool:
    """Whether ``key`` has a wildcard chunk (``*``, ``**``, ``a$*``)."""
    return "*" in key


class FuzzBus(InMemoryBus):
    """An in-memory bus that records subscriptions and which payload each delivery is.

    Attributes:
        received: Deliveries per subscription (key expression) of the node.
        rejected: Rejections (reason classes) per subscription, while ``phase`` is set.
        violations: Keys the node published on that it must not have (wildcards), and
            inputs on wildcard keys that made it publish.
    """

    def __init__(self, cell: str) -> None:
        super().__init__(cell)
        self.typed: list[tuple[str, type[Message]]] = []
        self.raw: list[str] = []
        self.direct: set[str] = set()  # key exprs whose callbacks do not go through the inbox
        self.current: Payload | None = None
        self.pending: dict[str, deque[tuple[Payload | None, str]]] = {}
        self.crashes: list[Crash] = []
        self.passed: Counter[str] = Counter()
        self.received: Counter[str] = Counter()
        self.rejected: dict[str, Counter[str]] = {}
        self.violations: list[str] = []
        #: Set while a key-space case runs: rejections are then counted in ``rejected``.
        self.phase = ""
        self._in_typed = False
        self._subscribing = ""
        #: ``.expr``: the subscription whose delivery (or handler) this thread runs.
        self.serving = threading.local()
        counted_reject = self.rejects.reject

        def reject(key: str, reason: str) -> None:
            if self.phase:
                sub = self.subscription_of(key)
                self.rejected.setdefault(sub, Counter())[reason_class(reason)] += 1
            counted_reject(key, reason)

        self.rejects.reject = reject  # type: ignore[method-assign]

    def subscription_of(self, key: str) -> str:
        """The node's subscription a delivery on ``key`` (now being decoded or handled)
        is for: the one that is delivering or handling it, else the plain one of that key."""
        current = getattr(self.serving, "expr", "")
        if current:
            return current
        mine = [e for e, _ in self.typed] + self.raw
        if key in mine:
            return key
        ke = zenoh.KeyExpr.autocanonize(key) if _valid(key) else None
        hits = [e for e in mine if ke is not None and zenoh.KeyExpr(e).intersects(ke)]
        return hits[0] if hits else "(unattributed)"

    def _delivered(self, key: str, direct: bool, expr: str) -> None:
        self.passed[key] += 1
        if not direct:
            # None for what the node publishes itself (its heartbeat, on health/*).
            mine = getattr(self.serving, "sending", False)
            self.pending.setdefault(key, deque()).append((self.current if mine else None, expr))

    def subscribe(
        self, key_expr: str, msg_type: type[Any], callback: MessageCallback[Any]
    ) -> Subscription:
        self.typed.append((key_expr, msg_type))
        direct = key_expr in self.direct

        def counted(key: str, msg: Any) -> None:
            self._delivered(key, direct, key_expr)
            try:
                callback(key, msg)
            except Exception:
                self.crashes.append(Crash(key, self.current, traceback.format_exc()))
                raise

        self._in_typed, self._subscribing = True, key_expr
        try:
            return super().subscribe(key_expr, msg_type, counted)
        finally:
            self._in_typed, self._subscribing = False, ""

    def subscribe_raw(self, key_expr: str, callback: RawCallback) -> Subscription:
        if self._in_typed:
            return super().subscribe_raw(key_expr, self._noting(self._subscribing, callback))
        self.raw.append(key_expr)
        direct = key_expr in self.direct

        def counted(sample: RawSample) -> None:
            self._delivered(sample.key, direct, key_expr)
            callback(sample)

        return super().subscribe_raw(key_expr, self._noting(key_expr, counted))

    def _noting(self, expr: str, callback: RawCallback) -> RawCallback:
        """``callback``, counting its deliveries for the node's subscription ``expr``."""
        if not expr:  # the test's own (watch)
            return callback

        def deliver(sample: RawSample) -> None:
            if self.current is not None and getattr(self.serving, "sending", False):
                self.received[expr] += 1  # a payload of the test's, not the node's own
            self.serving.expr = expr
            try:
                callback(sample)
            finally:
                self.serving.expr = ""

        return deliver

    def watch(self, key_expr: str, msg_type: type[Any], callback: MessageCallback[Any]) -> None:
        """Subscribe for the test itself: not recorded as the node's, and a payload that
        does not decode (a fuzzed one on a wildcard key) is ignored, not counted."""

        def on_sample(sample: RawSample) -> None:
            try:
                msg = self.codec.decode(sample.payload, msg_type, sample.encoding)
            except (msgspec.DecodeError, msgspec.ValidationError):
                return
            callback(sample.key, msg)

        InMemoryBus.subscribe_raw(self, key_expr, on_sample)

    def publish(self, key: str, msg: Message) -> None:
        """The node's publications: never on a wildcard key."""
        if wild(key) or not _valid(key):
            self.violations.append(f"published {type(msg).__name__} on {key[:120]!r}")
        super().publish(key, msg)

    def send(self, key: str, payload: Payload) -> None:
        self.current = payload
        self.serving.sending = True
        try:
            self.publish_raw(key, payload.data, payload.encoding)
        finally:
            self.current = None
            self.serving.sending = False

    def idle(self) -> bool:
        return not any(self.pending.values())


def _valid(key: str) -> bool:
    try:
        zenoh.KeyExpr.autocanonize(key)
    except zenoh.ZError:
        return False
    return True


@dataclass
class KeyStats:
    """What became of the key-space cases of one subscription.

    Attributes:
        keys: Odd keys tried, by label (``wildcard *``, ``long chunk``, ...).
        sent: Payloads published on them.
        refused: Publications the bus refused (keys zenoh does not take).
        unmatched: Payloads no subscription of the node received (the key does not match).
    """

    keys: dict[str, set[str]] = field(default_factory=dict)
    sent: int = 0
    refused: int = 0
    unmatched: int = 0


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
    keyspace: dict[str, KeyStats] = field(default_factory=dict)
    #: Deliveries handled per subscription during the key-space cases, and the
    #: deliveries each had received before them.
    handled: Counter[str] = field(default_factory=Counter)
    received_before: Counter[str] = field(default_factory=Counter)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def start(self) -> None:
        node, bus = self.node, self.bus
        for name in ("on_message", "on_raw"):
            setattr(node, name, self._wrap(getattr(node, name)))
        # Every payload reaches the handler: a tracker keeps only its newest frame, and
        # a frame dropped from its inbox would never be handled (nor drained).
        node.queue_depths = dict  # type: ignore[method-assign]

        def beat(_key: str, hb: Heartbeat) -> None:
            if hb.service == node.ctx.instance and hb.pid == os.getpid():
                self.beats.append(hb)  # not a fuzzed one put on health/*

        bus.watch(bus.key(f"health/{node.ctx.instance}"), Heartbeat, beat)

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
            payload, expr = queue[0] if queue else (None, "")
            bus.serving.expr = expr
            try:
                out = list(handler(*args))
            except Exception:
                bus.crashes.append(Crash(key, payload, traceback.format_exc()))
                return []
            finally:
                bus.serving.expr = ""
                if queue:
                    queue.popleft()
                if payload is not None and bus.phase:
                    self.handled[expr] += 1
            if out and wild(key):
                first = out[0][0][:120]
                bus.violations.append(f"{len(out)} outputs for {key[:120]!r}, first on {first!r}")
            return out

        return wrapped

    def send(self, key: str, payload: Payload, valid: bool = False) -> None:
        before = self.bus.passed[key]
        self.bus.send(key, payload)
        kind = "valid" if valid else payload.kind
        self.sent[key] += 1
        self.sent_kinds[kind] += 1
        if self.bus.passed[key] > before:
            self.accepted_kinds.setdefault(key, Counter())[kind] += 1

    def send_key(self, expr: str, label: str, key: str, payload: Payload) -> None:
        """Publish ``payload`` on the odd key ``key`` made for the subscription ``expr``."""
        stats = self.keyspace.setdefault(expr, KeyStats())
        stats.keys.setdefault(label, set()).add(key)
        stats.sent += 1
        before = sum(self.bus.received.values())
        try:
            self.bus.send(key, payload)
        except zenoh.ZError:
            stats.refused += 1
            return
        if sum(self.bus.received.values()) == before:
            stats.unmatched += 1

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


#: A 10,000-character chunk that is a valid name (lower-case letters).
LONG = "a" * 10_000
#: (label, chunk) put in place of a subscription's wildcard chunk.
_ODD_CHUNKS: tuple[tuple[str, str], ...] = (
    ("wildcard *", "*"),
    ("wildcard **", "**"),
    ("wildcard a$*", "fuzz$*"),
    ("wildcard $*a", "$*zz"),
    ("wildcard $*", "$*"),  # not canonical: zenoh refuses it (it means *)
    ("long chunk", LONG),
    ("long chunk", "É" * 10_000),
    ("non-ASCII", "caméra"),
    ("non-ASCII", "名前"),
    ("non-ASCII", "\U0001f916"),
    ("control char", "a\x00b"),
    ("control char", "\n"),
    ("control char", "\x7f\x1b[2J"),
    ("upper case", "Robot"),
    ("space", "a b"),
    ("extra chunk", "fuzz/extra"),
    ("empty chunk", ""),
    ("empty chunk", "a//b"),
    ("forbidden #?", "a#b"),
)


def odd_keys(key_expr: str) -> list[tuple[str, str]]:
    """(label, key) of odd keys a subscriber to ``key_expr`` may be put on.

    Its wildcard chunks (``*``, ``**``) replaced by each odd chunk: other wildcards,
    a 10,000-character chunk, non-ASCII and control characters, an extra or an empty
    chunk. Every other chunk, the cell's included, replaced by ``*``, by a ``$*``
    pattern and by ``**``: a put on such a key reaches this subscription (and maybe
    others). Some of these keys match nothing, some zenoh refuses: that is the point.
    """
    chunks = key_expr.split("/")
    out: list[tuple[str, str]] = []
    for i, c in enumerate(chunks):
        if c in ("*", "**"):
            for label, odd in _ODD_CHUNKS:
                out.append((label, "/".join([*chunks[:i], odd, *chunks[i + 1 :]])))
            continue
        if i == 0:
            continue  # hricell/: a key outside it is no subscriber's
        out.append(("wildcard * in the stream", "/".join([*chunks[:i], "*", *chunks[i + 1 :]])))
        out.append(
            ("wildcard a$* in the stream", "/".join([*chunks[:i], c[:1] + "$*", *chunks[i + 1 :]]))
        )
        out.append(("wildcard ** in the stream", "/".join([*chunks[:i], "**", *chunks[i + 1 :]])))
    out.append(("wildcard ** in the stream", "/".join([*chunks[:2], "**"])))
    if "**" not in chunks:
        out.append(("extra chunk", key_expr + "/fuzz"))
    return out


def distinct_keys(key_expr: str, n: int, long: int = 0) -> list[str]:
    """``n`` distinct keys matching the wildcard subscription ``key_expr`` (its first
    wildcard chunk replaced), the first ``long`` of them 10,000 characters long; none
    is a valid name (upper case)."""
    chunks = key_expr.split("/")
    i = next(i for i, c in enumerate(chunks) if c in ("*", "**"))
    return [
        "/".join([*chunks[:i], (f"K{j}" + LONG) if j < long else f"K{j}", *chunks[i + 1 :]])
        for j in range(n)
    ]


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
