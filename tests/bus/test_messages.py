"""Messages: round trips, generated schemas, and rejection of every kind of bad payload."""

from __future__ import annotations

import json

import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bus import (
    Codec,
    all_json_schemas,
    encoding_for,
    json_encoding_for,
    json_schema,
    schema_of_encoding,
)
from bus.messages import (
    ALL_MESSAGES,
    ArCommand,
    ArEvent,
    ArmEstimate,
    ArPart,
    ArParts,
    BenchPing,
    CameraInfo,
    CommandResult,
    CompressedImage,
    DriverCommand,
    FoxgloveTime,
    GestureEvent,
    HealthSummary,
    Heartbeat,
    JointState,
    MotionBound,
    Person,
    PointCloud,
    RawImage,
    RealPartPose,
    RealParts,
    RobotCommand,
    RobotStatus,
    ServiceHealth,
    SkeletonJoint,
    Skeletons,
    SpeedOverride,
    TruthPoints,
    check_finite,
)

codec = Codec()


def _examples() -> list[msgspec.Struct]:
    stamp = 1_700_000_000_123_456_789
    t = FoxgloveTime.from_ns(stamp)
    return [
        Heartbeat(
            stamp_ns=stamp,
            service="s",
            kind="k",
            host="h",
            pid=1,
            seq=2,
            uptime_s=1.0,
            period_s=0.5,
            rejected={"a": 1},
        ),
        HealthSummary(
            stamp_ns=stamp,
            services=(ServiceHealth(service="s", healthy=True, status="ok", age_s=0.1),),
            all_healthy=True,
        ),
        JointState(stamp_ns=stamp, names=("j1", "j2"), position_rad=(0.1, -0.2)),
        MotionBound(
            stamp_ns=stamp, names=("j1", "j2"), velocity_bound_rad_s=(1.5, 0.0), move_ids=("1:a",)
        ),
        SpeedOverride(stamp_ns=stamp, scale=0.5, stop=False, seq=3, separation_m=1.2),
        RawImage(
            stamp_ns=stamp,
            timestamp=t,
            width=2,
            height=2,
            encoding="16UC1",
            step=4,
            data=bytes(8),
        ),
        CompressedImage(stamp_ns=stamp, timestamp=t, format="jpeg", data=b"\xff\xd8"),
        PointCloud(stamp_ns=stamp, timestamp=t, frame_id="front_depth", data=bytes(24)),
        CameraInfo(
            stamp_ns=stamp,
            timestamp=t,
            width=640,
            height=480,
            K=(525.0, 0, 319.5, 0, 525.0, 239.5, 0, 0, 1),
        ),
        Skeletons(
            stamp_ns=stamp,
            frame_id="base",
            people=(
                Person(track_id=1, joints=(SkeletonJoint(name="head", position_m=(1, 2, 3)),)),
            ),
        ),
        GestureEvent(
            stamp_ns=stamp,
            frame_id="base",
            track_id=1,
            gesture="take",
            hand="right",
            position_m=(1.0, 0.2, 1.1),
            elbow_angle_deg=88.0,
        ),
        BenchPing(stamp_ns=stamp, seq=1, payload=b"\x00\x01"),
        TruthPoints(stamp_ns=stamp, frame_id="base", names=("m1",), positions_m=((0.1, 0.2, 0.3),)),
        RobotStatus(
            stamp_ns=stamp, speed_scale=0.5, moving=True, protective_stop=False, task="pick"
        ),
        ArmEstimate(
            stamp_ns=stamp,
            frame_id="base",
            camera="cam0",
            source="fused",
            q_rad=(0.1, 0.2),
            q_covariance_rad2=(1e-6, 0.0, 0.0, 1e-6),
            tool_position_m=(0.5, 0.0, 0.4),
            tool_quaternion_xyzw=(0.0, 0.0, 0.0, 1.0),
            markers_seen=3,
        ),
        RobotCommand(
            stamp_ns=stamp,
            request_id="m1",
            sender="program",
            kind="move_pose",
            position_m=(0.4, 0.1, 0.3),
            quaternion_xyzw=(1.0, 0.0, 0.0, 0.0),
            speed_fraction=0.5,
            tag="approach",
        ),
        CommandResult(
            stamp_ns=stamp, request_id="m1", sender="program", status="rejected", reason="why"
        ),
        DriverCommand(
            stamp_ns=stamp, action="move", request_id="1:m1", goal_rad=(0.1, 0.2), tag="t"
        ),
        ArParts(
            stamp_ns=stamp,
            frame_id="base",
            parts=(
                ArPart(
                    part_id=1,
                    part="bracket",
                    state="held",
                    position_m=(0.5, 0.2, 0.3),
                    quaternion_xyzw=(0.0, 0.0, 0.0, 1.0),
                    size_m=(0.06, 0.06, 0.04),
                    track_id=2,
                    hand="right",
                ),
            ),
        ),
        ArEvent(stamp_ns=stamp, frame_id="base", kind="refused", part_id=1, reason="the table"),
        ArCommand(stamp_ns=stamp, action="remove", part_id=1),
        RealParts(
            stamp_ns=stamp,
            frame_id="base",
            camera="top",
            parts=(
                RealPartPose(
                    position_m=(0.4, 0.25, 0.125), yaw_rad=0.3, size_m=(0.05, 0.05, 0.05), points=80
                ),
            ),
        ),
    ]


@pytest.mark.parametrize("msg", _examples(), ids=lambda m: type(m).__name__)
def test_round_trip(msg: msgspec.Struct) -> None:
    data = codec.encode(msg)  # type: ignore[arg-type]
    assert codec.decode(data, type(msg)) == msg  # type: ignore[arg-type]
    assert schema_of_encoding(encoding_for(type(msg))) == type(msg).SCHEMA  # type: ignore[attr-defined]


def test_every_message_has_an_example_and_a_schema() -> None:
    assert {type(m).SCHEMA for m in _examples()} == set(ALL_MESSAGES)  # type: ignore[attr-defined]
    schemas = all_json_schemas()
    assert set(schemas) == set(ALL_MESSAGES)
    for name, raw in schemas.items():
        doc = json.loads(raw)
        assert doc["title"] == name
        assert "$defs" in doc


def test_images_use_foxglove_schema_names_and_fields() -> None:
    assert RawImage.SCHEMA == "foxglove.RawImage"
    props = json_schema(RawImage)["$defs"]["RawImage"]["properties"]
    for field in ("timestamp", "frame_id", "width", "height", "encoding", "step", "data"):
        assert field in props


def _heartbeat_json(**override: object) -> bytes:
    base: dict[str, object] = {
        "stamp_ns": 5,
        "service": "s",
        "kind": "k",
        "host": "h",
        "pid": 1,
        "seq": 0,
        "uptime_s": 0.0,
        "period_s": 0.5,
    }
    base.update(override)
    return json.dumps(base).encode()


BAD_PAYLOADS = {
    "not json": (b"\xff\x00garbage", Heartbeat, "malformed"),
    "truncated": (_heartbeat_json()[:-5], Heartbeat, "truncated"),
    "wrong type": (_heartbeat_json(pid="one"), Heartbeat, "$.pid"),
    "negative stamp": (_heartbeat_json(stamp_ns=-1), Heartbeat, "$.stamp_ns"),
    "unknown version": (_heartbeat_json(schema_version=2), Heartbeat, "$.schema_version"),
    "missing field": (b'{"stamp_ns": 1}', Heartbeat, "required field"),
    "NaN (encoded as null)": (
        b'{"stamp_ns":1,"names":["a"],"position_rad":[null]}',
        JointState,
        "$.position_rad[0]",
    ),
    "infinite": (
        b'{"stamp_ns":1,"names":["a"],"position_rad":[1e999]}',
        JointState,
        "$.position_rad[0]",
    ),
    "wrong array length": (
        b'{"stamp_ns":1,"names":["a","b"],"position_rad":[0.1]}',
        JointState,
        "one per name",
    ),
    "vector of 2": (
        b'{"stamp_ns":1,"people":[{"track_id":1,"joints":[{"name":"head","position_m":[1,2]}]}]}',
        Skeletons,
        "length 3",
    ),
    "unknown joint": (
        b'{"stamp_ns":1,"people":[{"track_id":1,"joints":[{"name":"tail","position_m":[1,2,3]}]}]}',
        Skeletons,
        "$.people[0].joints[0].name",
    ),
    "scale out of range": (
        b'{"stamp_ns":1,"scale":1.5,"stop":false,"seq":1}',
        SpeedOverride,
        "$.scale",
    ),
    "stop with speed": (b'{"stamp_ns":1,"scale":0.5,"stop":true,"seq":1}', SpeedOverride, "stop"),
    "image size": (
        b'{"stamp_ns":0,"timestamp":{"sec":0,"nsec":0},"width":2,"height":2,'
        b'"encoding":"16UC1","step":4,"data":"AAAA"}',
        RawImage,
        "expected step * height",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_PAYLOADS))
def test_bad_payload_is_rejected_with_a_reason(case: str) -> None:
    payload, msg_type, expect = BAD_PAYLOADS[case]
    with pytest.raises((msgspec.DecodeError, msgspec.ValidationError)) as info:
        codec.decode(payload, msg_type, json_encoding_for(msg_type))
    assert expect.lower() in str(info.value).lower()


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@given(
    positions=st.lists(finite, min_size=0, max_size=12),
    stamp=st.integers(min_value=0, max_value=2**63 - 1),
)
def test_joint_state_round_trips_exactly(positions: list[float], stamp: int) -> None:
    names = tuple(f"j{i}" for i in range(len(positions)))
    msg = JointState(stamp_ns=stamp, names=names, position_rad=tuple(positions))
    assert codec.decode(codec.encode(msg), JointState) == msg


@given(st.integers(min_value=0, max_value=2**63 - 1))
def test_foxglove_time_splits_exactly(stamp: int) -> None:
    t = FoxgloveTime.from_ns(stamp)
    assert t.to_ns() == stamp and 0 <= t.nsec < 1_000_000_000


def test_constructing_a_bad_message_fails_at_the_source() -> None:
    with pytest.raises(ValueError, match="not finite"):
        JointState(stamp_ns=1, names=("a",), position_rad=(float("nan"),))


def test_real_parts_beyond_the_cell_are_refused_at_decode() -> None:
    # A finite position of 1e200 m overflowed the assembly program's distances.
    import pytest as _pytest

    from bus.messages.ar import RealPartPose

    with _pytest.raises(ValueError, match="beyond 10000 m"):
        RealPartPose(position_m=(1e200, 0.0, 0.0), yaw_rad=0.0, size_m=(0.05, 0.05, 0.05), points=3)
    with _pytest.raises(ValueError, match="size_m"):
        RealPartPose(position_m=(0.4, 0.0, 0.1), yaw_rad=0.0, size_m=(1e300, 0.05, 0.05), points=3)


_BAD = st.sampled_from([float("nan"), float("inf"), float("-inf")])


@given(
    st.lists(st.floats(allow_nan=False, allow_infinity=False), max_size=12),
    st.integers(0, 12),
    _BAD,
)
def test_check_finite_names_the_first_bad_value_whatever_the_container(
    values: list[float], at: int, bad: float
) -> None:
    # The sum is the fast path; the value-by-value loop names the culprit. Finite values
    # whose sum overflows (1e308 twice) still pass.
    check_finite("f", values)
    check_finite("f", tuple(values))
    check_finite("f", [1e308, 1e308, -1e308])
    at = min(at, len(values))
    with_bad = [*values[:at], bad, *values[at:]]
    for container in (with_bad, tuple(with_bad), iter(with_bad)):
        with pytest.raises(ValueError, match=rf"^f\[{at}\] = .* is not finite$"):
            check_finite("f", container)


@pytest.mark.parametrize("field", ["position_m", "velocity_m_s", "covariance_m2"])
def test_a_joint_names_the_field_that_is_not_finite(field: str) -> None:
    ok = {
        "position_m": (1.0, 2.0, 3.0),
        "velocity_m_s": (0.0, 0.0, 0.0),
        "covariance_m2": (0.01,) * 9,
    }
    SkeletonJoint(name="head", **ok)  # type: ignore[arg-type]
    # Finite, and the sum overflows: not "not finite" (a position so far is refused below).
    SkeletonJoint(name="head", position_m=(0.0, 0.0, 0.0), velocity_m_s=(1e308, 1e308, 0.0))
    bad = dict(ok)
    bad[field] = (float("nan"), *ok[field][1:])
    with pytest.raises(ValueError, match=rf"^head\.{field}\[0\] = nan is not finite$"):
        SkeletonJoint(name="head", **bad)  # type: ignore[arg-type]
    # A wrong-length covariance is that, even with a NaN in it (the order of the checks).
    with pytest.raises(ValueError, match=r"covariance_m2 has 4 entries"):
        SkeletonJoint(name="head", position_m=(0.0, 0.0, 0.0), covariance_m2=(float("nan"),) * 4)


def test_a_joint_beyond_any_cell_is_refused_with_its_value_and_the_limit() -> None:
    # 1e300 m is finite, but the AR overlay's hand pose overflowed on it (the fuzz test).
    SkeletonJoint(name="hand_left", position_m=(1e4, -1e4, 0.0))  # at the limit: accepted
    for bad in ((2e4, 0.0, 0.0), (0.0, -1e300, 0.0), (0.0, 0.0, 1.7976931348623157e308)):
        axis = next(i for i, v in enumerate(bad) if v)
        with pytest.raises(
            ValueError,
            match=rf"^hand_left\.position_m\[{axis}\] = .* is beyond 10000 m of the base$",
        ):
            SkeletonJoint(name="hand_left", position_m=bad)
    # Through the decoder: a validation error, counted and logged by the bus.
    import msgspec

    from bus import Codec

    msg = Skeletons(
        stamp_ns=1,
        frame_id="base",
        people=(
            Person(track_id=1, joints=(SkeletonJoint(name="head", position_m=(0.0, 0.0, 1.0)),)),
        ),
    )
    raw = Codec().encode(msg).replace(b"[0.0,0.0,1.0]", b"[0.0,0.0,1e300]")
    with pytest.raises(msgspec.ValidationError, match=r"head\.position_m\[2\] = 1e\+300 is beyond"):
        Codec().decode(raw, Skeletons)
