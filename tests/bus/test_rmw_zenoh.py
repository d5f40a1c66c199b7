"""ROS 2's wire format on zenoh (bus/rmw_zenoh.py): rmw_zenoh's key expressions,
discovery tokens and attachment byte for byte, with bad input refused with a reason."""

from __future__ import annotations

import re
import struct

import pytest

pytest.importorskip("rosbags", reason="rosbags is not installed (pip install 'hricell[ros2]')")

from bus.rmw_zenoh import (
    Attachment,
    LivelinessEntity,
    Qos,
    RosWire,
    dds_type_name,
    liveliness_keyexpr,
    parse_liveliness,
    topic_keyexpr,
)

WIRE = RosWire()


def test_the_key_expression_is_rmw_zenohs() -> None:
    h = WIRE.type_hash("sensor_msgs/msg/JointState")
    assert re.fullmatch(r"RIHS01_[0-9a-f]{64}", h)
    key = topic_keyexpr(0, "/joint_states", "sensor_msgs/msg/JointState", h)
    assert key == f"0/joint_states/sensor_msgs::msg::dds_::JointState_/{h}"
    assert topic_keyexpr(42, "/cell/speed", "std_msgs/msg/Float64", "x").startswith(
        "42/cell/speed/std_msgs::msg::dds_::Float64_/"
    )
    for bad in ("joint_states", "/a//b", "/a/"):
        with pytest.raises(ValueError, match="absolute ROS name"):
            topic_keyexpr(0, bad, "std_msgs/msg/Float64", "x")
    with pytest.raises(ValueError, match=r"\[0, 232\]"):
        topic_keyexpr(233, "/a", "std_msgs/msg/Float64", "x")
    with pytest.raises(ValueError, match="package/msg/Type"):
        dds_type_name("std_msgs/Float64")


def test_the_attachment_is_int64_int64_and_the_gid_as_a_sequence() -> None:
    gid = bytes(range(1, 17))
    a = Attachment(sequence_number=3, source_timestamp_ns=1_700_000_000_123_456_789, source_gid=gid)
    raw = a.encode()
    # little-endian int64s, then the gid as zenoh-ext's sequence: a LEB128 length (16)
    assert raw == struct.pack("<qqB", 3, 1_700_000_000_123_456_789, 16) + gid
    assert Attachment.decode(raw) == a
    with pytest.raises(ValueError, match="attachment"):
        Attachment.decode(raw[:10])
    with pytest.raises(ValueError, match="16"):
        Attachment(1, 1, b"short")


def test_bad_cdr_is_refused_with_a_reason() -> None:
    with pytest.raises(ValueError, match="sensor_msgs/msg/JointState: not its CDR"):
        WIRE.decode("sensor_msgs/msg/JointState", b"\x00\x01\x00\x00\x01")


def test_a_token_is_rmw_zenohs_layout_and_reads_back() -> None:
    h = WIRE.type_hash("tf2_msgs/msg/TFMessage")
    e = LivelinessEntity(
        domain_id=3, zid="5f1e", node_id=0, entity_id=4, kind="MP", enclave="/",
        namespace="/", node="hricell_bridge", topic="/tf_static",
        ros_type="tf2_msgs::msg::dds_::TFMessage_", type_hash=h,
        qos=Qos(durability="transient_local", depth=1),
    )  # fmt: skip
    key = liveliness_keyexpr(e)
    # rmw_zenoh's liveliness_utils.cpp: '/' in names as '%', the QoS fields empty at
    # its defaults (reliable, volatile, keep-last 42, infinite, automatic)
    assert key == (
        f"@ros2_lv/3/5f1e/0/4/MP/%/%/hricell_bridge/%tf_static/"
        f"tf2_msgs::msg::dds_::TFMessage_/{h}/:1:,1:,:,:,,"
    )
    assert parse_liveliness(key) == e
    node = LivelinessEntity(3, "5f1e", 0, 0, "NN", "/", "/cell", "hricell_bridge")
    assert liveliness_keyexpr(node) == "@ros2_lv/3/5f1e/0/0/NN/%/%cell/hricell_bridge"
    assert parse_liveliness(liveliness_keyexpr(node)) == node
    assert Qos().keyexpr() == "::,10:,:,:,,"
    assert Qos("best_effort", depth=42).keyexpr() == "2::,:,:,:,,"
    assert Qos.parse("2::,:,:,:,,") == Qos("best_effort", depth=42)


def test_bad_tokens_are_refused_with_a_reason() -> None:
    for bad, why in (
        ("@ros2_lv/0/z/0/0/NN/%/%", "not @ros2_lv"),
        ("@other/0/z/0/0/NN/%/%/n", "not @ros2_lv"),
        ("@ros2_lv/0/z/0/0/XX/%/%/n", "entity 'XX'"),
        ("@ros2_lv/x/z/0/0/NN/%/%/n", "numbers"),
        ("@ros2_lv/0/z/0/1/MP/%/%/n/%t", "needs topic"),
        ("@ros2_lv/0/z/0/1/MP/%/%/n/%t/T/H/9::,:,:,:,,", "not one rmw_zenoh writes"),
        ("@ros2_lv/0/z/0/1/MP/%/%/n/%t/T/H/::", "six"),
    ):
        with pytest.raises(ValueError, match=why):
            parse_liveliness(bad)
    with pytest.raises(ValueError, match="needs topic"):
        liveliness_keyexpr(LivelinessEntity(0, "z", 0, 1, "MP", "/", "/", "n"))
    with pytest.raises(ValueError, match="depth"):
        Qos(depth=0)
