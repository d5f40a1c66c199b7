"""Foxglove's own protobuf messages on the bus, through Foxglove's published classes:
``foxglove.PointCloud`` (a depth camera's decimated cloud), ``foxglove.CameraCalibration``
(``camera_info``) and ``foxglove.CompressedImage`` (JPEG overlays and colour).

They cross the bus and go into recordings as Foxglove's messages exactly, so a
recording's channels are Foxglove's schemas (foxglove-sdk's FileDescriptorSets), not
hricell's look-alikes. Unlike the raw images (:mod:`bus.raw_image_protobuf`,
hand-written for speed on 614 KB frames at 30 Hz), these are small: each codec here is
foxglove-schemas-protobuf's generated class, and both libraries are imported with the
first such message, not with the bus. hricell's ``stamp_ns`` is the message's
``timestamp`` (equal by construction) and its ``schema_version`` the reader's; a decoded
message is validated as the JSON decoder validates it.

Point clouds are in one layout (:class:`bus.messages.PointCloud`): ``x``, ``y``, ``z``
as float32 at offsets 0, 4, 8, a 12-byte stride, the pose at the frame's origin; a
cloud in any other layout is refused with what differs, never reinterpreted.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable
from typing import Any

import msgspec

from bus.messages import POINT_STRIDE_B, CameraInfo, CompressedImage, Message, PointCloud

__all__ = ["FOXGLOVE_PROTOBUF", "decode_with", "encode_with", "schema_of"]

_FLOAT32 = 7  # foxglove.PackedElementField.NumericType.FLOAT32
#: The fields of hricell's point cloud layout: (name, offset, numeric type).
_LAYOUT = (("x", 0, _FLOAT32), ("y", 4, _FLOAT32), ("z", 8, _FLOAT32))


def _fail(schema: str, what: str) -> msgspec.DecodeError:
    return msgspec.DecodeError(f"{schema} protobuf: {what}")


@functools.cache
def _proto(schema: str) -> Any:
    """Foxglove's generated class of ``foxglove.<Name>``."""
    name = schema.split(".", 1)[1]
    return getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)


def _cloud_to(msg: PointCloud, p: Any) -> None:
    field = _proto("foxglove.PackedElementField")
    p.point_stride = POINT_STRIDE_B
    p.fields.extend(field(name=n, offset=o, type=t) for n, o, t in _LAYOUT)
    p.data = msg.data
    p.pose.orientation.w = 1.0


def _cloud_from(p: Any) -> dict[str, Any]:
    layout = tuple((f.name, f.offset, f.type) for f in p.fields)
    if layout != _LAYOUT or p.point_stride != POINT_STRIDE_B:
        raise _fail(
            "foxglove.PointCloud",
            f"fields {layout} with point_stride {p.point_stride}: hricell reads only "
            f"{_LAYOUT} (x, y, z float32) with point_stride {POINT_STRIDE_B}",
        )
    pos, q = p.pose.position, p.pose.orientation
    if (pos.x, pos.y, pos.z) != (0.0, 0.0, 0.0) or (q.x, q.y, q.z, abs(q.w)) not in (
        (0.0, 0.0, 0.0, 1.0),
        (0.0, 0.0, 0.0, 0.0),  # an absent pose
    ):
        raise _fail(
            "foxglove.PointCloud",
            "pose is not the frame's origin: hricell's clouds are in frame_id's axes",
        )
    return {"data": p.data}


_CALIBRATION = ("width", "height", "distortion_model")
_MATRICES = ("D", "K", "R", "P")


def _calibration_to(msg: CameraInfo, p: Any) -> None:
    for name in _CALIBRATION:
        setattr(p, name, getattr(msg, name))
    for name in _MATRICES:
        getattr(p, name).extend(getattr(msg, name))


def _calibration_from(p: Any) -> dict[str, Any]:
    out = {name: getattr(p, name) for name in _CALIBRATION}
    out.update({name: tuple(getattr(p, name)) for name in _MATRICES})
    return out


def _compressed_to(msg: CompressedImage, p: Any) -> None:
    p.format, p.data = msg.format, msg.data


def _compressed_from(p: Any) -> dict[str, Any]:
    return {"format": p.format, "data": p.data}


#: Schema -> (hricell type, fill the proto from a message, the message's fields from
#: one, the field written last). The last field is one the decoder refuses when it is
#: missing or cut (protobuf has no end marker; fields may come in any order): so a
#: message cut anywhere is refused, never read as a shorter valid one.
FOXGLOVE_PROTOBUF: dict[str, tuple[type[Message], Callable[..., None], Callable[..., Any], str]] = {
    "foxglove.PointCloud": (PointCloud, _cloud_to, _cloud_from, "fields"),
    "foxglove.CameraCalibration": (CameraInfo, _calibration_to, _calibration_from, "K"),
    "foxglove.CompressedImage": (CompressedImage, _compressed_to, _compressed_from, "format"),
}


def encode_with(schema: str) -> Callable[[Any], bytes]:
    """The encoder of ``schema`` (one of :data:`FOXGLOVE_PROTOBUF`)."""
    _, fill, _, last = FOXGLOVE_PROTOBUF[schema]

    def encode(msg: Any) -> bytes:
        cls = _proto(schema)
        p = cls(frame_id=msg.frame_id)
        p.timestamp.seconds, p.timestamp.nanos = msg.timestamp.sec, msg.timestamp.nsec
        fill(msg, p)
        # Protobuf merges concatenated messages: the whole message, its last field apart.
        tail = cls()
        value = getattr(p, last)
        if isinstance(value, str):
            setattr(tail, last, value)
        else:
            getattr(tail, last).extend(value)
        p.ClearField(last)
        out: bytes = p.SerializeToString() + tail.SerializeToString()
        return out

    return encode


def decode_with(schema: str) -> Callable[[bytes | memoryview], Any]:
    """The decoder of ``schema``: Foxglove's message into the validated hricell type.

    The decoder raises ``msgspec.DecodeError`` for bytes that are not the message (or a
    layout hricell does not read, named) and ``msgspec.ValidationError`` for a message
    that is not valid (the JSON decoder's checks and messages).
    """
    msg_type, _, read, _ = FOXGLOVE_PROTOBUF[schema]

    def decode(payload: bytes | memoryview) -> Any:
        from google.protobuf.message import DecodeError as ProtoDecodeError

        try:
            p = _proto(schema).FromString(bytes(payload))
        except ProtoDecodeError as exc:
            raise _fail(schema, str(exc)) from None
        sec, nsec = p.timestamp.seconds, p.timestamp.nanos
        values = {
            "stamp_ns": sec * 1_000_000_000 + nsec,
            "timestamp": {"sec": sec, "nsec": nsec},
            "frame_id": p.frame_id,
            **read(p),
        }
        return msgspec.convert(values, msg_type)

    return decode


def schema_of(schema: str) -> Callable[[], bytes]:
    """The binary ``FileDescriptorSet`` of ``schema``, foxglove-sdk's, loaded once."""

    @functools.cache
    def descriptors() -> bytes:
        import foxglove.messages

        cls = getattr(foxglove.messages, schema.split(".", 1)[1])
        return bytes(cls.get_schema().data)

    return descriptors
