"""Encoding of messages on the wire and in recordings: JSON, or protobuf for Foxglove's
image, calibration and point cloud messages.

Messages are JSON so that any tool can publish or read the bus; an MCAP recording
holds exactly the bytes that crossed it. The zenoh encoding is
``application/json;<schema>``, e.g. ``application/json;hricell.Heartbeat``.

Raw images (``foxglove.RawImage``, the depth frames) are protobuf,
``application/protobuf;foxglove.RawImage``: as JSON their pixels are base64, a
third larger and far slower to encode and to decode (see
:mod:`bus.raw_image_protobuf`). A receiver still takes a JSON raw image (older
recordings, other tools): the encoding's MIME type says which decoder runs. So are
Foxglove's other messages hricell carries, ``foxglove.CameraCalibration``,
``foxglove.CompressedImage`` and ``foxglove.PointCloud``, exactly as Foxglove defines
them (:mod:`bus.foxglove_protobuf`); they too are still read as JSON.
"""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import msgspec

from bus.foxglove_protobuf import FOXGLOVE_PROTOBUF, decode_with, encode_with, schema_of
from bus.messages import ALL_MESSAGES, Message
from bus.raw_image_protobuf import decode_raw_image, encode_raw_image, file_descriptor_set

__all__ = [
    "JSON_ENCODING",
    "PROTOBUF_ENCODING",
    "Codec",
    "all_json_schemas",
    "encoding_for",
    "json_encoding_for",
    "json_schema",
    "message_encoding_of",
    "protobuf_schema",
    "schema_of_encoding",
]

JSON_ENCODING = "application/json"
PROTOBUF_ENCODING = "application/protobuf"

#: Schemas that travel as protobuf: (encoder, decoder, binary FileDescriptorSet).
_PROTOBUF: dict[
    str, tuple[Callable[[Any], bytes], Callable[[bytes | memoryview], Any], Callable[[], bytes]]
]
_PROTOBUF = {
    "foxglove.RawImage": (encode_raw_image, decode_raw_image, file_descriptor_set),
    **{s: (encode_with(s), decode_with(s), schema_of(s)) for s in FOXGLOVE_PROTOBUF},
}

M = TypeVar("M", bound=Message)


@functools.cache
def encoding_for(msg_type: type[Message]) -> str:
    """The zenoh encoding ``msg_type`` is published with (cached: it is used per publish)."""
    mime = PROTOBUF_ENCODING if msg_type.SCHEMA in _PROTOBUF else JSON_ENCODING
    return f"{mime};{msg_type.SCHEMA}"


def json_encoding_for(msg_type: type[Message]) -> str:
    """The zenoh encoding of ``msg_type`` as JSON (which every type also decodes from)."""
    return f"{JSON_ENCODING};{msg_type.SCHEMA}"


def message_encoding_of(encoding: str) -> str:
    """The MCAP message encoding (``protobuf`` or ``json``) of a zenoh encoding string.

    Anything not ``application/protobuf`` is taken for JSON, as before raw images
    were protobuf: a payload that is not JSON then fails to decode and is counted.
    """
    return "protobuf" if encoding.partition(";")[0] == PROTOBUF_ENCODING else "json"


def protobuf_schema(schema: str) -> bytes | None:
    """The binary FileDescriptorSet of a protobuf schema, None if ``schema`` is JSON."""
    entry = _PROTOBUF.get(schema)
    return entry[2]() if entry else None


def schema_of_encoding(encoding: str) -> str:
    """The schema name carried in an encoding string ("" if there is none)."""
    _, sep, schema = encoding.partition(";")
    return schema if sep else ""


class Codec:
    """Encodes messages and decodes payloads into validated messages.

    Decoders are built once per type and reused; msgspec validates types,
    ranges, array lengths and versions while decoding, and each struct's
    ``__post_init__`` checks what types cannot say (finite values, sizes). The
    protobuf decoder ends in the same validation.
    """

    def __init__(self) -> None:
        self._encoder = msgspec.json.Encoder()
        self._decoders: dict[type[Any], Callable[[bytes | memoryview], Any]] = {}

    def encode(self, msg: Message) -> bytes:
        """Serialise ``msg`` in its wire format (:func:`encoding_for` names it)."""
        entry = _PROTOBUF.get(msg.SCHEMA)
        return entry[0](msg) if entry else self._encoder.encode(msg)

    def encode_json(self, msg: Message) -> bytes:
        """Serialise ``msg`` to JSON, whatever its wire format."""
        return self._encoder.encode(msg)

    def decode(self, payload: bytes | memoryview, msg_type: type[M], encoding: str = "") -> M:
        """Decode and validate ``payload`` as ``msg_type``.

        Args:
            payload: The bytes.
            msg_type: The message type expected.
            encoding: The zenoh encoding the payload came with; its MIME type picks
                JSON or protobuf. "" means ``msg_type``'s own wire format.

        Raises:
            msgspec.DecodeError: Not valid JSON or protobuf, or protobuf for a type
                that has no protobuf form.
            msgspec.ValidationError: Well-formed, but not a valid ``msg_type``.
        """
        entry = _PROTOBUF.get(msg_type.SCHEMA)
        wire = message_encoding_of(encoding) if encoding else ("protobuf" if entry else "json")
        if wire == "protobuf":
            if entry is None:
                raise msgspec.DecodeError(
                    f"{msg_type.SCHEMA} has no protobuf form (got {encoding!r}); "
                    f"it travels as {JSON_ENCODING}"
                )
            result_pb: M = entry[1](payload)
            return result_pb
        return self._json_decode(msg_type)(payload)

    def decoder_of(self, msg_type: type[M]) -> Callable[[bytes | memoryview], M]:
        """``decode(payload, msg_type)`` in the type's own wire format, looked up once:
        a subscription keeps it rather than finding it again per payload."""
        entry = _PROTOBUF.get(msg_type.SCHEMA)
        if entry is not None:
            decode_pb: Callable[[bytes | memoryview], M] = entry[1]
            return decode_pb
        return self._json_decode(msg_type)

    def _json_decode(self, msg_type: type[M]) -> Callable[[bytes | memoryview], M]:
        found = self._decoders.get(msg_type)
        if found is not None:
            known: Callable[[bytes | memoryview], M] = found
            return known
        raw = msgspec.json.Decoder(msg_type).decode

        def decode(payload: bytes | memoryview) -> M:
            try:
                return raw(payload)
            except RecursionError:
                # msgspec recurses into nested arrays and objects (also into a field it
                # skips): a payload nested ~1000 deep is refused as malformed, not
                # left to kill the subscriber's thread.
                raise msgspec.DecodeError(
                    f"nested deeper than {sys.getrecursionlimit()} levels"
                ) from None

        self._decoders[msg_type] = decode
        return decode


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
