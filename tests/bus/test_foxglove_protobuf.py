"""Foxglove's own protobuf messages on the bus through Foxglove's published classes:
point clouds (in the one layout hricell writes, built from depth images as
backproject_depth does), camera calibrations and compressed images."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud as Proto
from google.protobuf import descriptor_pb2

from bus import Codec, encoding_for
from bus.codec import protobuf_schema
from bus.messages import FoxgloveTime, PointCloud
from sensors import KINECT_V1_DEPTH, point_cloud_message
from sensors.pinhole import backproject_depth

codec = Codec()
STAMP = 1_700_000_000_123_456_789


def cloud(n: int = 3) -> PointCloud:
    xyz = np.arange(3 * n, dtype="<f4").reshape(n, 3)
    return PointCloud(
        stamp_ns=STAMP,
        timestamp=FoxgloveTime.from_ns(STAMP),
        frame_id="front_depth",
        data=xyz.tobytes(),
    )


def test_a_cloud_is_foxgloves_message_and_comes_back_whole() -> None:
    msg = cloud()
    assert encoding_for(PointCloud) == "application/protobuf;foxglove.PointCloud"
    p = Proto.FromString(codec.encode(msg))
    assert [(f.name, f.offset, f.type) for f in p.fields] == [
        ("x", 0, PackedElementField.FLOAT32),
        ("y", 4, PackedElementField.FLOAT32),
        ("z", 8, PackedElementField.FLOAT32),
    ]
    assert p.point_stride == 12 and p.frame_id == "front_depth"
    assert p.timestamp.ToNanoseconds() == STAMP and p.pose.orientation.w == 1.0
    assert codec.decode(codec.encode(msg), PointCloud) == msg
    assert msg.points == 3
    schema = protobuf_schema("foxglove.PointCloud")
    names = [f.name for f in descriptor_pb2.FileDescriptorSet.FromString(schema).file]
    assert "foxglove/PointCloud.proto" in names


def _proto() -> Proto:
    p = Proto.FromString(codec.encode(cloud()))
    return p


@pytest.mark.parametrize(
    ("change", "expect"),
    [
        (lambda p: setattr(p, "point_stride", 16), "hricell reads only"),
        (lambda p: setattr(p.fields[2], "type", PackedElementField.FLOAT64), "hricell reads only"),
        (lambda p: p.fields.pop(), "hricell reads only"),
        (lambda p: setattr(p.pose.position, "x", 0.5), "pose is not the frame's origin"),
    ],
)
def test_other_layouts_are_refused_with_what_differs(change, expect: str) -> None:
    p = _proto()
    change(p)
    with pytest.raises(msgspec.DecodeError, match=expect):
        codec.decode(p.SerializeToString(), PointCloud)


def test_a_partial_point_and_junk_are_refused() -> None:
    p = _proto()
    p.data = p.data[:-4]
    with pytest.raises(msgspec.ValidationError, match="not a whole number of 12 B points"):
        codec.decode(p.SerializeToString(), PointCloud)
    with pytest.raises(msgspec.DecodeError):
        codec.decode(b"\xff\xff\xff", PointCloud)


def test_a_depth_image_gives_the_points_backproject_depth_gives_at_its_kept_pixels() -> None:
    k = KINECT_V1_DEPTH
    depth = np.full((k.height, k.width), 1500, dtype=np.uint16)
    depth[:100, :] = 0  # no data: no points
    msg = point_cloud_message(k, STAMP, "front_depth", depth, stride_px=16)
    xyz = np.frombuffer(msg.data, "<f4").reshape(-1, 3)
    rows = len(range(0, k.height, 16)) - len(range(0, 100, 16))
    assert len(xyz) == rows * len(range(0, k.width, 16))
    full = backproject_depth(k, depth.astype(float) / 1000.0)
    v, u = np.mgrid[0 : k.height : 16, 0 : k.width : 16]
    kept = full[v, u][depth[v, u] > 0]
    np.testing.assert_allclose(xyz, kept, atol=1e-6)
    assert msg.frame_id == "front_depth" and msg.stamp_ns == STAMP


def test_calibrations_and_compressed_images_are_foxgloves_messages_too() -> None:
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage as ProtoJpeg

    from bus.messages import CameraInfo, CompressedImage
    from sensors import camera_info_message

    info = camera_info_message(KINECT_V1_DEPTH, STAMP, "front_depth")
    assert encoding_for(CameraInfo) == "application/protobuf;foxglove.CameraCalibration"
    p = CameraCalibration.FromString(codec.encode(info))
    assert (p.width, p.height, p.frame_id, p.distortion_model) == (
        640,
        480,
        "front_depth",
        "plumb_bob",
    )
    assert tuple(p.K) == info.K and tuple(p.P) == info.P and p.timestamp.ToNanoseconds() == STAMP
    assert codec.decode(codec.encode(info), CameraInfo) == info
    # validated as the JSON decoder validates, with its messages
    p.K[0] = 0.0
    with pytest.raises(msgspec.ValidationError, match="focal lengths"):
        codec.decode(p.SerializeToString(), CameraInfo)
    jpeg = CompressedImage(
        stamp_ns=STAMP, timestamp=FoxgloveTime.from_ns(STAMP), frame_id="front_rgb",
        format="jpeg", data=b"\xff\xd8\xff",
    )  # fmt: skip
    q = ProtoJpeg.FromString(codec.encode(jpeg))
    assert (q.format, q.data, q.frame_id) == ("jpeg", b"\xff\xd8\xff", "front_rgb")
    assert codec.decode(codec.encode(jpeg), CompressedImage) == jpeg
    q.format = "gif"
    with pytest.raises(msgspec.ValidationError, match="format"):
        codec.decode(q.SerializeToString(), CompressedImage)
    # what was JSON before (older recordings, other tools) is still read
    old = codec.encode_json(info)
    assert codec.decode(old, CameraInfo, "application/json;foxglove.CameraCalibration") == info


def test_every_cut_of_these_messages_is_refused() -> None:
    from bus.messages import CompressedImage
    from sensors import camera_info_message

    jpeg = CompressedImage(
        stamp_ns=STAMP, timestamp=FoxgloveTime.from_ns(STAMP), frame_id="f",
        format="png", data=b"\x89PNG",
    )  # fmt: skip
    for msg in (cloud(), camera_info_message(KINECT_V1_DEPTH, STAMP, "front_depth"), jpeg):
        payload = codec.encode(msg)
        for n in range(len(payload)):
            with pytest.raises((msgspec.DecodeError, msgspec.ValidationError)):
                codec.decode(payload[:n], type(msg))
