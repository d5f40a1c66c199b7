"""What every bus implementation shares: typed publish, decoding subscriptions."""

from __future__ import annotations

import abc
import logging
import threading
from collections.abc import Callable
from typing import Protocol, TypeVar

import msgspec

from bus.codec import Codec, encoding_for, schema_of_encoding
from bus.keys import stream_key
from bus.messages import Message
from bus.rejects import RejectCounter

__all__ = ["BaseBus", "MessageCallback", "RawCallback", "RawSample", "Subscription"]

M = TypeVar("M", bound=Message)


class RawSample(msgspec.Struct, frozen=True):
    """A payload as it crossed the bus.

    A msgspec struct rather than a dataclass: one is built per delivered payload, on
    the transport's thread, where a frozen dataclass costs several times as much to
    build (docs/bench.md, "The bus's Python per payload").

    Attributes:
        key: The concrete key it was published on.
        payload: The bytes.
        encoding: zenoh encoding string, e.g. ``application/json;hricell.Heartbeat``.
        received_ns: Receiver's wall clock when it arrived (nanoseconds).
    """

    key: str
    payload: bytes
    encoding: str
    received_ns: int


class Subscription(Protocol):
    """A live subscription; ``close()`` stops delivery."""

    def close(self) -> None: ...


MessageCallback = Callable[[str, M], None]
RawCallback = Callable[[RawSample], None]


class BaseBus(abc.ABC):
    """Typed messaging on top of a raw put/subscribe transport.

    Callbacks run on the transport's delivery thread and must be quick; the
    service runtime hands messages to the service through bounded queues.

    Args:
        cell: The cell id (first chunk after ``hricell/`` in every key).
        logger: Logger for rejected payloads and failing callbacks.
    """

    def __init__(self, cell: str, logger: logging.Logger | None = None) -> None:
        self.cell = cell
        self.logger = logger or logging.getLogger("hricell.bus")
        self.codec = Codec()
        self.rejects = RejectCounter(self.logger)
        self._callback_errors = 0
        self._lock = threading.Lock()

    # --- transport, supplied by subclasses -------------------------------------------
    @abc.abstractmethod
    def publish_raw(self, key: str, payload: bytes, encoding: str) -> None:
        """Publish bytes as they are (replay, bridges, fuzzing)."""

    @abc.abstractmethod
    def subscribe_raw(self, key_expr: str, callback: RawCallback) -> Subscription:
        """Deliver every payload on keys matching ``key_expr``, undecoded."""

    @abc.abstractmethod
    def close(self) -> None:
        """Undeclare everything and close the session."""

    def wait_connected(self, timeout_s: float) -> bool:
        """Wait until the bus reaches at least one other session; True if it did.

        The in-memory bus is always connected.
        """
        return True

    # --- typed layer -----------------------------------------------------------------
    def key(self, stream: str) -> str:
        """The full key of ``stream`` in this bus's cell."""
        return stream_key(self.cell, stream)

    def publish(self, key: str, msg: Message) -> None:
        """Encode and publish ``msg`` on ``key``."""
        self.publish_raw(key, self.codec.encode(msg), encoding_for(type(msg)))

    def subscribe(
        self, key_expr: str, msg_type: type[M], callback: MessageCallback[M]
    ) -> Subscription:
        """Deliver decoded ``msg_type`` messages on keys matching ``key_expr``.

        A payload that does not decode or validate is dropped, counted per key
        in :attr:`rejects` and logged at most once per key per second; the
        callback never sees it. An exception raised by the callback is logged
        and counted, and delivery goes on.
        """
        handle = self._typed_handler(msg_type, callback)
        return self.subscribe_raw(key_expr, lambda s: handle(s.key, s.payload, s.encoding))

    def _typed_handler(
        self, msg_type: type[M], callback: MessageCallback[M]
    ) -> Callable[[str, bytes, str], None]:
        """``handle(key, payload, encoding)``: check the schema, decode, validate, deliver;
        every failure is counted, nothing raises. Shared by every bus implementation.

        ``encoding`` is the zenoh encoding string the payload came with ("" for the
        type's own, which skips parsing it); its MIME type picks the decoder and its
        schema must be the type's (a payload without a schema is tried as the type)."""
        expected = msg_type.SCHEMA
        decode = self.codec.decode
        decode_own = self.codec.decoder_of(msg_type)

        def handle(key: str, payload: bytes, encoding: str) -> None:
            try:
                if not encoding:  # the type's own wire format, the common case
                    msg = decode_own(payload)
                else:
                    schema = schema_of_encoding(encoding)
                    if schema and schema != expected:
                        self.rejects.reject(key, f"schema {schema!r}, expected {expected!r}")
                        return
                    msg = decode(payload, msg_type, encoding)
            except (msgspec.DecodeError, msgspec.ValidationError) as exc:
                self.rejects.reject(key, f"{expected}: {exc}")
                return
            try:
                callback(key, msg)
            except Exception:
                with self._lock:
                    self._callback_errors += 1
                self.logger.exception("callback for %s failed", key)

        return handle

    @property
    def callback_errors(self) -> int:
        """How many times a subscriber callback raised."""
        with self._lock:
            return self._callback_errors

    def __enter__(self) -> BaseBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
