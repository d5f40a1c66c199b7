"""``foxglove.RawImage`` in protobuf's wire format, so depth frames cross the bus as bytes.

A depth frame is 614 KB of pixels. As JSON it is 819 KB of base64, whose encoding
and decoding would be a large share of a tracker's work per frame (docs/bench.md,
"Raw images as protobuf"). Protobuf carries the pixels as they are, and Foxglove reads
protobuf MCAP channels natively. The message is exactly Foxglove's ``foxglove.RawImage``
(its schema comes from foxglove-sdk, :func:`file_descriptor_set`): hricell's
``stamp_ns`` is the message's ``timestamp`` (the two are equal by construction), and
its ``schema_version`` is the one this code reads. Frames written before (by hricell
0.x, with ``stamp_ns`` as field 16 and ``schema_version`` as field 17) still decode:
those two fields are read when present and checked as before.

The encoder and decoder are written by hand (seven fields, no protobuf runtime in
the services); the tests check them against Google's protobuf library, built
from :func:`file_descriptor_set`. Decoding follows protobuf's rules (fields in any
order, the last of a repeated scalar wins, unknown fields skipped, absent fields
zero) and then validates the message exactly as the JSON decoder does.
"""

from __future__ import annotations

import functools
import struct
from typing import Any

import msgspec

from bus.messages import RawImage

__all__ = ["FIELDS", "LEGACY_FIELDS", "decode_raw_image", "encode_raw_image", "file_descriptor_set"]

# Wire types.
_VARINT, _I64, _LEN, _I32 = 0, 1, 2, 5

#: Field number -> (name, protobuf type) of Foxglove's message.
FIELDS: dict[int, tuple[str, str]] = {
    1: ("timestamp", "google.protobuf.Timestamp"),
    2: ("width", "fixed32"),
    3: ("height", "fixed32"),
    4: ("encoding", "string"),
    5: ("step", "fixed32"),
    6: ("data", "bytes"),
    7: ("frame_id", "string"),
}
#: Fields that frames written by hricell 0.x carry beside Foxglove's (read, never written).
LEGACY_FIELDS: dict[int, tuple[str, str]] = {
    16: ("stamp_ns", "int64"),
    17: ("schema_version", "uint32"),
}
_WIRE_TYPE = {"fixed32": _I32, "string": _LEN, "bytes": _LEN, "int64": _VARINT, "uint32": _VARINT}
_WIRE_TYPE["google.protobuf.Timestamp"] = _LEN
_WIRE_NAMES = {0: "varint", 1: "64-bit", 2: "length-delimited", 3: "group", 4: "group", 5: "32-bit"}
_FIXED32 = struct.Struct("<I")


def _varint(value: int) -> bytes:
    """Protobuf varint of ``value`` (negative values as 64-bit two's complement)."""
    if value < 0:
        value += 1 << 64
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _tag(number: int, wire_type: int) -> bytes:
    return _varint(number << 3 | wire_type)


def _len_field(number: int, payload: bytes) -> bytes:
    return _tag(number, _LEN) + _varint(len(payload)) + payload


def _timestamp(sec: int, nsec: int) -> bytes:
    out = b""
    if sec:
        out += _tag(1, _VARINT) + _varint(sec)
    if nsec:
        out += _tag(2, _VARINT) + _varint(nsec)
    return out


def encode_raw_image(msg: RawImage) -> bytes:
    """Serialise ``msg`` as Foxglove's message (every field written, the pixels copied
    once). The pixels go last, so that a frame cut anywhere is refused (protobuf allows
    any order): a cut before them leaves too few pixels, one within them a field
    running past the end."""
    head = b"".join(
        (
            _len_field(7, msg.frame_id.encode()),
            _len_field(1, _timestamp(msg.timestamp.sec, msg.timestamp.nsec)),
            _tag(2, _I32) + _FIXED32.pack(msg.width),
            _tag(3, _I32) + _FIXED32.pack(msg.height),
            _len_field(4, msg.encoding.encode()),
            _tag(5, _I32) + _FIXED32.pack(msg.step),
            _tag(6, _LEN) + _varint(len(msg.data)),
        )
    )
    return b"".join((head, msg.data))


def _fail(what: str) -> msgspec.DecodeError:
    return msgspec.DecodeError(f"foxglove.RawImage protobuf: {what}")


def _read_varint(buf: bytes, pos: int) -> tuple[int, int]:
    """(value, next position) of the varint at ``pos``; at most 10 bytes."""
    value = shift = 0
    end = len(buf)
    while True:
        if pos >= end:
            raise _fail(f"varint cut off at byte {pos} of {end}")
        b = buf[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value & ((1 << 64) - 1), pos
        shift += 7
        if shift >= 70:
            raise _fail(f"varint longer than 10 bytes at byte {pos}")


def _signed(value: int, bits: int) -> int:
    value &= (1 << bits) - 1
    return value - (1 << bits) if value >> (bits - 1) else value


def _fields(buf: bytes, start: int, end: int) -> list[tuple[int, int, Any]]:
    """(number, wire type, value) of every field in ``buf[start:end]``; a length-delimited
    value is a (start, end) pair, so the pixels are sliced once, by the caller."""
    out: list[tuple[int, int, Any]] = []
    pos = start
    value: Any
    while pos < end:
        key, pos = _read_varint(buf, pos)
        number, wire_type = key >> 3, key & 7
        if number == 0:
            raise _fail(f"field number 0 at byte {pos}")
        if wire_type == _VARINT:
            value, pos = _read_varint(buf, pos)
        elif wire_type == _LEN:
            n, pos = _read_varint(buf, pos)
            if n > end - pos:
                raise _fail(f"field {number} is {n} B long, only {end - pos} B are left")
            value = (pos, pos + n)
            pos += n
        elif wire_type in (_I32, _I64):
            size = 4 if wire_type == _I32 else 8
            if size > end - pos:
                raise _fail(f"field {number} needs {size} B, only {end - pos} B are left")
            value = int.from_bytes(buf[pos : pos + size], "little")
            pos += size
        else:
            raise _fail(f"field {number} has wire type {wire_type} (groups are not supported)")
        out.append((number, wire_type, value))
    if pos != end:
        raise _fail(f"the last field runs past the end ({pos} > {end})")
    return out


def _text(buf: bytes, span: tuple[int, int], name: str) -> str:
    try:
        return buf[span[0] : span[1]].decode()
    except UnicodeDecodeError as exc:
        raise _fail(f"{name} is not UTF-8: {exc.reason} at byte {span[0] + exc.start}") from None


def decode_raw_image(payload: bytes | memoryview) -> RawImage:
    """Decode and validate a protobuf ``foxglove.RawImage``.

    Raises:
        msgspec.DecodeError: Not a well-formed protobuf message of this schema.
        msgspec.ValidationError: Well-formed, but not a valid :class:`RawImage`
            (the same checks, and the same messages, as the JSON decoder's).
    """
    buf = bytes(payload)
    sec = nsec = 0
    values: dict[str, Any] = {"width": 0, "height": 0, "encoding": "", "step": 0}
    values["frame_id"] = ""
    data = (0, 0)
    for number, wire_type, value in _fields(buf, 0, len(buf)):
        field = FIELDS.get(number) or LEGACY_FIELDS.get(number)
        if field is None:
            continue  # unknown field: skipped, as protobuf does
        name, kind = field
        if wire_type != _WIRE_TYPE[kind]:
            raise _fail(
                f"field {number} ({name}) is {_WIRE_NAMES[wire_type]}, "
                f"expected {_WIRE_NAMES[_WIRE_TYPE[kind]]} ({kind})"
            )
        if number == 1:
            # A repeated message field merges, so each occurrence updates the last one.
            for sub, sub_wire, sub_value in _fields(buf, value[0], value[1]):
                if sub in (1, 2) and sub_wire != _VARINT:
                    raise _fail(f"timestamp field {sub} is {_WIRE_NAMES[sub_wire]}, not varint")
                if sub == 1:
                    sec = _signed(sub_value, 64)
                elif sub == 2:
                    nsec = _signed(sub_value, 32)
        elif number == 6:
            data = value
        elif kind == "string":
            values[name] = _text(buf, value, name)
        elif kind == "int64":
            values[name] = _signed(value, 64)
        elif kind == "uint32":
            values[name] = value & 0xFFFFFFFF
        else:
            values[name] = value
    values["timestamp"] = {"sec": sec, "nsec": nsec}
    # Foxglove's message has no stamp of its own: it is the timestamp (a legacy frame's
    # field 16 is checked against it by the message's own validation).
    values.setdefault("stamp_ns", sec * 1_000_000_000 + nsec)
    values["data"] = buf[data[0] : data[1]]
    # convert checks types and ranges and runs __post_init__ (sizes, stamps), whose
    # ValueErrors it raises as ValidationError, as the JSON decoder does.
    return msgspec.convert(values, RawImage)


@functools.cache
def file_descriptor_set() -> bytes:
    """The binary ``FileDescriptorSet`` of ``foxglove.RawImage`` and its imports, as
    foxglove-sdk publishes it (what MCAP's protobuf channels carry)."""
    from foxglove.messages import RawImage as FoxgloveRawImage  # only the recorder's need

    return bytes(FoxgloveRawImage.get_schema().data)
