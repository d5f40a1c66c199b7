"""Encoding of messages on the wire and in recordings: JSON with a schema tag.

JSON (not a binary format) so that any tool can publish or read the bus and an
MCAP recording holds exactly the bytes that crossed it. The zenoh encoding is
``application/json;<schema>``, e.g. ``application/json;hricell.Heartbeat``.
"""

from __future__ import annotations

import functools
import json
from typing import Any, TypeVar

import msgspec

from bus.messages import ALL_MESSAGES, Message

__all__ = [
    "JSON_ENCODING",
    "Codec",
    "all_json_schemas",
    "encoding_for",
    "json_schema",
    "schema_of_encoding",
]

JSON_ENCODING = "application/json"

M = TypeVar("M", bound=Message)


@functools.cache
def encoding_for(msg_type: type[Message]) -> str:
    """The zenoh encoding string for ``msg_type`` (cached: it is used per publish)."""
    return f"{JSON_ENCODING};{msg_type.SCHEMA}"


def schema_of_encoding(encoding: str) -> str:
    """The schema name carried in an encoding string ("" if there is none)."""
    _, sep, schema = encoding.partition(";")
    return schema if sep else ""


class Codec:
    """Encodes messages and decodes payloads into validated messages.

    Decoders are built once per type and reused; msgspec validates types,
    ranges, array lengths and versions while decoding, and each struct's
    ``__post_init__`` checks what types cannot say (finite values, sizes).
    """

    def __init__(self) -> None:
        self._encoder = msgspec.json.Encoder()
        self._decoders: dict[type[Any], msgspec.json.Decoder[Any]] = {}

    def encode(self, msg: Message) -> bytes:
        """Serialise ``msg`` to JSON bytes."""
        return self._encoder.encode(msg)

    def decode(self, payload: bytes | memoryview, msg_type: type[M]) -> M:
        """Decode and validate ``payload`` as ``msg_type``.

        Raises:
            msgspec.DecodeError: Not valid JSON.
            msgspec.ValidationError: Valid JSON that is not a valid ``msg_type``.
        """
        dec = self._decoders.get(msg_type)
        if dec is None:
            dec = self._decoders[msg_type] = msgspec.json.Decoder(msg_type)
        result: M = dec.decode(payload)
        return result


def json_schema(msg_type: type[Message]) -> dict[str, Any]:
    """The JSON schema of ``msg_type``, generated from the type itself."""
    schema: dict[str, Any] = msgspec.json.schema(msg_type)
    schema["title"] = msg_type.SCHEMA
    return schema


def all_json_schemas() -> dict[str, bytes]:
    """Every registered message's JSON schema, by schema name, as UTF-8 JSON."""
    return {
        name: json.dumps(json_schema(t), indent=2, sort_keys=True).encode()
        for name, t in sorted(ALL_MESSAGES.items())
    }
