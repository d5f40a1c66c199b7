"""ROS 2's wire format on zenoh (bus/rmw_zenoh.py): rmw_zenoh's key expressions and
attachment byte for byte, and CDR that rosbags decodes, both ways, with bad input
refused with a reason."""

from __future__ import annotations

import re
import struct

import pytest

pytest.importorskip("rosbags", reason="rosbags is not installed (pip install 'hricell[ros2]')")

from bus.messages import JointState, SpeedOverride
from bus.rmw_zenoh import Attachment, RosWire, dds_type_name, topic_keyexpr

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


def test_a_joint_state_round_trips_through_cdr() -> None:
    js = JointState(
        stamp_ns=1_700_000_000_123_456_789,
        names=("shoulder_pan_joint", "elbow_joint"),
        position_rad=(0.1, -1.2),
        velocity_rad_s=(0.0, 0.5),
    )
    cdr = WIRE.encode("sensor_msgs/msg/JointState", WIRE.joint_state_to_ros(js))
    assert cdr[:4] == b"\x00\x01\x00\x00"  # CDR, little-endian
    ros = WIRE.store.deserialize_cdr(cdr, "sensor_msgs/msg/JointState")  # rosbags itself
    assert list(ros.name) == ["shoulder_pan_joint", "elbow_joint"]
    assert ros.header.stamp.sec == 1_700_000_000 and ros.header.stamp.nanosec == 123_456_789
    assert WIRE.joint_state_from_ros(ros) == js


def test_bad_cdr_and_bad_joint_states_are_refused_with_a_reason() -> None:
    with pytest.raises(ValueError, match="sensor_msgs/msg/JointState: not its CDR"):
        WIRE.decode("sensor_msgs/msg/JointState", b"\x00\x01\x00\x00\x01")
    t = WIRE.store.types
    bad = t["sensor_msgs/msg/JointState"](
        header=t["std_msgs/msg/Header"](stamp=WIRE._time(1), frame_id="base"),
        name=["a", "b"],
        position=__import__("numpy").array([0.1]),
        velocity=__import__("numpy").array([]),
        effort=__import__("numpy").array([]),
    )
    with pytest.raises(ValueError, match="position_rad"):
        WIRE.joint_state_from_ros(bad)


def test_the_speed_override_is_a_float64_and_a_stop_is_zero() -> None:
    for ov, want in (
        (SpeedOverride(stamp_ns=1, scale=0.4, stop=False, seq=1), 0.4),
        (SpeedOverride(stamp_ns=1, scale=0.0, stop=True, seq=2), 0.0),
    ):
        cdr = WIRE.encode("std_msgs/msg/Float64", WIRE.override_to_ros(ov))
        assert WIRE.decode("std_msgs/msg/Float64", cdr).data == want
