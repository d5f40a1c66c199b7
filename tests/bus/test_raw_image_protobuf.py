"""Raw images as protobuf: the hand-written codec against Google's protobuf, on the bus
and in recordings."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import msgspec
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from bus import Codec, InMemoryBus, encoding_for, json_encoding_for
from bus.mcap_reader import RecordingReader
from bus.mcap_writer import McapRecorder
from bus.messages import IMAGE_ENCODINGS, FoxgloveTime, Heartbeat, RawImage
from bus.raw_image_protobuf import (
    _varint,
    decode_raw_image,
    encode_raw_image,
    file_descriptor_set,
)

codec = Codec()


def _proto_class() -> Any:
    fds = descriptor_pb2.FileDescriptorSet.FromString(file_descriptor_set())
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.RawImage"))


PROTO = _proto_class()


def image(
    stamp_ns: int = 1_700_000_000_123_456_789,
    width: int = 4,
    height: int = 3,
    encoding: str = "16UC1",
    pad: int = 0,
    frame_id: str = "cam0_depth",
    fill: int = 7,
) -> RawImage:
    step = width * IMAGE_ENCODINGS[encoding] + pad
    return RawImage(
        stamp_ns=stamp_ns,
        timestamp=FoxgloveTime.from_ns(stamp_ns),
        frame_id=frame_id,
        width=width,
        height=height,
        encoding=encoding,  # type: ignore[arg-type]
        step=step,
        data=bytes((fill + i) % 256 for i in range(step * height)),
    )


images = st.builds(
    image,
    stamp_ns=st.integers(0, 2**63 - 1),
    width=st.integers(0, 9),
    height=st.integers(0, 7),
    encoding=st.sampled_from(sorted(IMAGE_ENCODINGS)),
    pad=st.integers(0, 3),
    frame_id=st.text(max_size=12),
    fill=st.integers(0, 255),
)


def _as_proto(msg: RawImage) -> Any:
    p = PROTO(
        width=msg.width,
        height=msg.height,
        encoding=msg.encoding,
        step=msg.step,
        data=msg.data,
        frame_id=msg.frame_id,
    )
    p.timestamp.seconds, p.timestamp.nanos = msg.timestamp.sec, msg.timestamp.nsec
    return p


def test_the_schema_is_foxgloves_raw_image_field_for_field() -> None:
    fields = {f.number: (f.name, f.type) for f in PROTO.DESCRIPTOR.fields}
    t = descriptor_pb2.FieldDescriptorProto
    assert PROTO.DESCRIPTOR.full_name == "foxglove.RawImage"
    # Foxglove's schemas/proto/foxglove/RawImage.proto, field for field.
    assert fields == {
        1: ("timestamp", t.TYPE_MESSAGE),
        2: ("width", t.TYPE_FIXED32),
        3: ("height", t.TYPE_FIXED32),
        4: ("encoding", t.TYPE_STRING),
        5: ("step", t.TYPE_FIXED32),
        6: ("data", t.TYPE_BYTES),
        7: ("frame_id", t.TYPE_STRING),
    }
    # What the recorder writes is Foxglove's published schema, byte for byte.
    from foxglove.messages import RawImage as FoxgloveRawImage
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage as PublishedRawImage

    assert file_descriptor_set() == bytes(FoxgloveRawImage.get_schema().data)
    msg = image()
    published = PublishedRawImage.FromString(encode_raw_image(msg))
    assert (published.width, published.frame_id, published.data) == (4, "cam0_depth", msg.data)
    assert published.timestamp.ToNanoseconds() == msg.stamp_ns
    assert PROTO.DESCRIPTOR.fields_by_name["timestamp"].message_type.full_name == (
        "google.protobuf.Timestamp"
    )


@settings(max_examples=150, deadline=None)
@given(images)
def test_google_protobuf_reads_what_we_write_and_we_read_what_it_writes(msg: RawImage) -> None:
    ours = encode_raw_image(msg)
    theirs = PROTO.FromString(ours)
    assert theirs == _as_proto(msg)
    assert decode_raw_image(ours) == msg
    # Google's serialiser leaves out zero fields and orders them its own way.
    assert decode_raw_image(_as_proto(msg).SerializeToString()) == msg
    assert codec.decode(codec.encode(msg), RawImage) == msg


def test_repeated_fields_take_the_last_and_unknown_fields_are_skipped() -> None:
    msg = image()
    first = _as_proto(image(width=99, frame_id="old")).SerializeToString()
    unknown = PROTO()
    unknown.ParseFromString(b"\xa0\x06\x05" + b"\xaa\x06\x02hi")  # fields 100 (varint), 101
    payload = first + unknown.SerializeToString() + encode_raw_image(msg)
    assert decode_raw_image(payload) == msg
    theirs = PROTO.FromString(payload)
    theirs.DiscardUnknownFields()
    assert theirs == _as_proto(msg)


def test_frames_of_hricell_0x_with_its_two_extra_fields_still_decode() -> None:
    msg = image()
    legacy = encode_raw_image(msg) + b"\x80\x01" + _varint(msg.stamp_ns) + b"\x88\x01\x01"
    assert decode_raw_image(legacy) == msg
    # Their stamp was checked against the timestamp, and still is.
    wrong = encode_raw_image(msg) + b"\x80\x01" + _varint(msg.stamp_ns + 1)
    with pytest.raises(msgspec.ValidationError, match="differs from stamp_ns"):
        decode_raw_image(wrong)
    with pytest.raises(msgspec.ValidationError, match="schema_version"):
        decode_raw_image(encode_raw_image(msg) + b"\x88\x01\x02")


def test_every_cut_of_a_frame_is_refused_with_a_reason() -> None:
    payload = encode_raw_image(image())
    for n in range(len(payload)):
        with pytest.raises((msgspec.DecodeError, msgspec.ValidationError)) as info:
            decode_raw_image(payload[:n])
        assert str(info.value)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200), st.integers(0, 400), st.binary(max_size=8))
def test_random_and_spliced_bytes_raise_only_decode_errors(
    junk: bytes, at: int, insert: bytes
) -> None:
    good = encode_raw_image(image())
    for payload in (junk, good[:at] + insert + good[at:]):
        try:
            decode_raw_image(payload)
        except (msgspec.DecodeError, msgspec.ValidationError):
            pass


@pytest.mark.parametrize(
    ("proto_fields", "expect"),
    [
        ({"step": 9}, "data has 24 B, expected step * height = 27 B"),
        ({"step": 2}, "step = 2 B < width * 2 B"),
        ({"encoding": "yuv9"}, "encoding"),
    ],
)
def test_invalid_images_get_the_json_decoders_reasons(
    proto_fields: dict[str, Any], expect: str
) -> None:
    p = _as_proto(image())
    for name, value in proto_fields.items():
        setattr(p, name, value)
    with pytest.raises(msgspec.ValidationError, match=re.escape(expect)):
        decode_raw_image(p.SerializeToString())


def test_a_timestamp_before_the_epoch_is_refused() -> None:
    p = _as_proto(image())
    p.timestamp.seconds = -5
    with pytest.raises(msgspec.ValidationError, match=re.escape("$.timestamp.sec")):
        decode_raw_image(p.SerializeToString())


def test_a_field_of_the_wrong_wire_type_is_named() -> None:
    payload = b"\x12\x01x" + encode_raw_image(image())  # field 2 (width) length-delimited
    with pytest.raises(msgspec.DecodeError, match=r"field 2 \(width\) is length-delimited"):
        decode_raw_image(payload)
    with pytest.raises(msgspec.DecodeError, match="frame_id is not UTF-8"):
        decode_raw_image(encode_raw_image(image()) + b"\x3a\x02\xff\xfe")


def test_the_encoding_string_picks_the_decoder() -> None:
    msg = image()
    assert encoding_for(RawImage) == "application/protobuf;foxglove.RawImage"
    assert encoding_for(Heartbeat) == "application/json;hricell.Heartbeat"
    as_json = codec.encode_json(msg)
    assert codec.decode(as_json, RawImage, json_encoding_for(RawImage)) == msg
    with pytest.raises(msgspec.DecodeError):
        codec.decode(as_json, RawImage)  # JSON is not protobuf
    hb = Heartbeat(
        stamp_ns=1, service="s", kind="k", host="h", pid=1, seq=0, uptime_s=0.0, period_s=1.0
    )
    with pytest.raises(msgspec.DecodeError, match=r"hricell\.Heartbeat has no protobuf form"):
        codec.decode(codec.encode(hb), Heartbeat, "application/protobuf;hricell.Heartbeat")


def test_the_bus_takes_protobuf_and_json_images_and_counts_what_it_cannot_read() -> None:
    bus = InMemoryBus("c1")
    got: list[RawImage] = []
    bus.subscribe("hricell/c1/camera/*/depth", RawImage, lambda _k, m: got.append(m))
    msg = image()
    key = "hricell/c1/camera/a/depth"
    bus.publish(key, msg)
    bus.publish_raw(key, codec.encode_json(msg), json_encoding_for(RawImage))
    bus.publish_raw(key, codec.encode_json(msg), encoding_for(RawImage))  # JSON sent as protobuf
    bus.publish_raw(key, encode_raw_image(msg)[:-3], encoding_for(RawImage))
    assert got == [msg, msg]
    assert bus.rejects.total() == 2


def test_recordings_keep_protobuf_frames_readable_by_foxglove_and_by_replay(
    tmp_path: Path,
) -> None:
    from bus.base_bus import RawSample

    msg = image()
    path = tmp_path / "frames.mcap"
    rec = McapRecorder(path)
    key = "hricell/c1/camera/a/depth"
    rec.write(RawSample(key, codec.encode(msg), encoding_for(RawImage), 10))
    rec.write(RawSample(key + "2", codec.encode_json(msg), json_encoding_for(RawImage), 11))
    rec.close()
    with open(path, "rb") as f:
        found = {
            channel.topic: (channel.message_encoding, schema.encoding, schema.data, m.data)
            for schema, channel, m in make_reader(f).iter_messages()
            if schema is not None
        }
    enc, schema_enc, schema_data, data = found[key]
    assert (enc, schema_enc, schema_data) == ("protobuf", "protobuf", file_descriptor_set())
    assert PROTO.FromString(data) == _as_proto(msg)  # what a protobuf reader such as Foxglove does
    assert found[key + "2"][:2] == ("json", "jsonschema")
    back = {m.key: m for m in RecordingReader(path).messages()}
    for k in (key, key + "2"):
        assert codec.decode(back[k].data, RawImage, back[k].encoding) == msg
    assert back[key].encoding == "application/protobuf;foxglove.RawImage"


def test_protobuf_and_json_images_cross_real_zenoh_sessions(port: int) -> None:
    from bus import BusConfig, ZenohBus

    from ..conftest import wait_until

    endpoint = f"tcp/127.0.0.1:{port}"
    listener = ZenohBus(BusConfig(mode="peer", connect=(), listen=(endpoint,)), "zi")
    sender = ZenohBus(BusConfig(mode="peer", connect=(endpoint,), listen=()), "zi")
    try:
        got: list[RawImage] = []
        key = listener.key("camera/a/depth")
        listener.subscribe(key, RawImage, lambda _k, m: got.append(m))
        assert sender.wait_connected(10.0)
        msg = image(width=64, height=48)
        sender.publish(key, msg)  # protobuf, the subscription's own encoding
        sender.publish_raw(key, codec.encode_json(msg), json_encoding_for(RawImage))
        sender.publish_raw(key, codec.encode_json(msg), encoding_for(RawImage))  # mislabelled
        wait_until(lambda: len(got) == 2 and listener.rejects.total() == 1, 10.0, "2 + 1 reject")
        assert got == [msg, msg]
    finally:
        sender.close()
        listener.close()
