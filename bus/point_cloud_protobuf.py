"""``foxglove.PointCloud`` in protobuf's wire format, through Foxglove's published classes.

A depth camera's decimated cloud (``camera/<name>/points``) crosses the bus and goes
into recordings as Foxglove's own message, so a recording's 3D panel draws it. Unlike
the raw images (:mod:`bus.raw_image_protobuf`, hand-written for speed on 614 KB frames
at 30 Hz), clouds are small and sent about once a second: this codec is
foxglove-schemas-protobuf's generated class, and the schema foxglove-sdk's. Both
libraries are imported on the first cloud, not with the bus.

hricell writes and reads one layout (:class:`bus.messages.PointCloud`): ``x``, ``y``,
``z`` as float32 at offsets 0, 4, 8, a 12-byte stride, the pose at the frame's origin.
A cloud in any other layout is refused with what differs, never reinterpreted.
"""

from __future__ import annotations

import functools
from typing import Any

import msgspec

from bus.messages import POINT_STRIDE_B, PointCloud

__all__ = ["decode_point_cloud", "encode_point_cloud", "point_cloud_schema"]

_FLOAT32 = 7  # foxglove.PackedElementField.NumericType.FLOAT32
#: The fields of hricell's layout: (name, offset, numeric type).
_LAYOUT = (("x", 0, _FLOAT32), ("y", 4, _FLOAT32), ("z", 8, _FLOAT32))


@functools.cache
def _classes() -> tuple[Any, Any]:
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud as Proto

    return Proto, PackedElementField


def _fail(what: str) -> msgspec.DecodeError:
    return msgspec.DecodeError(f"foxglove.PointCloud protobuf: {what}")


def encode_point_cloud(msg: PointCloud) -> bytes:
    """Serialise ``msg`` as Foxglove's message (identity pose, x/y/z float32)."""
    proto, field = _classes()
    p = proto(
        frame_id=msg.frame_id,
        point_stride=POINT_STRIDE_B,
        fields=[field(name=n, offset=o, type=t) for n, o, t in _LAYOUT],
        data=msg.data,
    )
    p.timestamp.seconds, p.timestamp.nanos = msg.timestamp.sec, msg.timestamp.nsec
    p.pose.orientation.w = 1.0
    out: bytes = p.SerializeToString()
    return out


def decode_point_cloud(payload: bytes | memoryview) -> PointCloud:
    """Decode and validate a protobuf ``foxglove.PointCloud`` in hricell's layout.

    Raises:
        msgspec.DecodeError: Not protobuf, or a layout other than hricell's (named).
        msgspec.ValidationError: Well-formed, but not a valid :class:`PointCloud`.
    """
    from google.protobuf.message import DecodeError as ProtoDecodeError

    proto, _ = _classes()
    try:
        p = proto.FromString(bytes(payload))
    except ProtoDecodeError as exc:
        raise _fail(str(exc)) from None
    layout = tuple((f.name, f.offset, f.type) for f in p.fields)
    if layout != _LAYOUT or p.point_stride != POINT_STRIDE_B:
        raise _fail(
            f"fields {layout} with point_stride {p.point_stride}: hricell reads only "
            f"{_LAYOUT} (x, y, z float32) with point_stride {POINT_STRIDE_B}"
        )
    pos, q = p.pose.position, p.pose.orientation
    if (pos.x, pos.y, pos.z) != (0.0, 0.0, 0.0) or (q.x, q.y, q.z, abs(q.w)) not in (
        (0.0, 0.0, 0.0, 1.0),
        (0.0, 0.0, 0.0, 0.0),  # an absent pose
    ):
        raise _fail("pose is not the frame's origin: hricell's clouds are in frame_id's axes")
    sec, nsec = p.timestamp.seconds, p.timestamp.nanos
    values = {
        "stamp_ns": sec * 1_000_000_000 + nsec,
        "timestamp": {"sec": sec, "nsec": nsec},
        "frame_id": p.frame_id,
        "data": p.data,
    }
    return msgspec.convert(values, PointCloud)


@functools.cache
def point_cloud_schema() -> bytes:
    """The binary ``FileDescriptorSet`` of ``foxglove.PointCloud``, foxglove-sdk's."""
    from foxglove.messages import PointCloud as FoxglovePointCloud

    return bytes(FoxglovePointCloud.get_schema().data)
