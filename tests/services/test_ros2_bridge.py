"""The ROS 2 bridge's pure parts: its settings, its core (every conversion both ways,
decoded with rosbags), what it refuses and counts, and that it fails closed; and the
access control of a secured cell with a bridge."""

from __future__ import annotations

import datetime as dt
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("rosbags", reason="rosbags is not installed (pip install 'hricell[ros2]')")

from bus import Codec, ConfigError
from bus.messages import (
    HealthSummary,
    JointState,
    Person,
    ServiceHealth,
    SkeletonJoint,
    Skeletons,
    SpeedOverride,
)
from bus.rmw_zenoh import RosWire
from configs import CONFIGS_DIR
from kinematics import ArmModel, load_robot_config
from services.cellconfig import load_cell_config
from services.ros2_bridge.convert import RosConverter
from services.ros2_bridge.core import BridgeCore, BridgeInputError
from services.ros2_bridge.settings import Ros2BridgeSettings
from services.runtime.access_control import cell_access_control
from services.runtime.router_session import router_bus_config
from tools.certs.cell import cell_identities, make_cell_certs

from ..conftest import free_port
from ..faults.fuzz_payloads import Payload, bad_payloads
from ..faults.fuzz_seeds import seed as fuzz_seed
from .test_security_config import may_publish

WIRE = RosWire()
CONV = RosConverter(WIRE.store)
ARM = ArmModel.from_config(load_robot_config(CONFIGS_DIR / "robots/ur5e.toml"))
JOINTS = tuple(j.name for j in ARM.config.joints)
CELL = "ros1"


def _hash(t: str) -> str:
    return WIRE.type_hash(t)


def _key(topic: str, ros_type: str) -> str:
    pkg, _, name = ros_type.split("/")
    return f"0/{topic[1:]}/{pkg}::msg::dds_::{name}_/{_hash(ros_type)}"


def _shipped() -> Ros2BridgeSettings:
    s = load_cell_config(CONFIGS_DIR / "ros2_cell.toml").services["ros2"].settings
    assert isinstance(s, Ros2BridgeSettings)
    return s


def _core(s: Ros2BridgeSettings | None = None) -> BridgeCore:
    return BridgeCore(s or _shipped(), CELL, WIRE, ARM)


def _ros_joint_state(names: list[str], pos: list[float], stamp_ns: int = 1_700_000_000_5) -> bytes:
    # built as a ROS driver would, unchecked: the ROS side can send any lengths
    msg = WIRE.store.types["sensor_msgs/msg/JointState"](
        header=CONV.header(stamp_ns, "base_link"),
        name=names,
        position=np.array(pos, dtype=np.float64),
        velocity=np.zeros(0),
        effort=np.zeros(0),
    )
    return WIRE.encode("sensor_msgs/msg/JointState", msg)


JS_KEY = _key("/joint_states", "sensor_msgs/msg/JointState")


def test_settings_refuse_what_the_bridge_cannot_do() -> None:
    def bad(**kw: Any) -> str:
        with pytest.raises((ValueError, msgspec.ValidationError)) as e:
            msgspec.convert(kw, Ros2BridgeSettings)
        return str(e.value)

    t = {"topic": "/x", "type": "std_msgs/msg/Float64", "stream": "robot/joint_state"}
    msg = bad(subscribe=[t])
    assert "subscribe[0]" in msg and "sensor_msgs/msg/JointState" in msg  # the options
    assert "absolute" in bad(publish=[t | {"topic": "x", "stream": "safety/speed_override"}])
    tf = {"topic": "/tf", "type": "tf2_msgs/msg/TFMessage", "stream": "robot/joint_state"}
    assert "needs `robot`" in bad(publish=[tf])
    f64 = {"topic": "/s", "type": "std_msgs/msg/Float64", "stream": "safety/speed_override"}
    assert "mapped twice" in bad(
        publish=[f64, f64 | {"type": "diagnostic_msgs/msg/DiagnosticArray"}]
    )
    assert "camera/a/b/depth <-> sensor_msgs/msg/Image is not a mapping" in bad(
        subscribe=[{"topic": "/i", "type": "sensor_msgs/msg/Image", "stream": "camera/a/b/depth"}]
    )
    assert "norm" in bad(
        static_transforms=[
            {"parent": "a", "child": "b", "xyz_m": [0, 0, 0], "quaternion_xyzw": [0, 0, 0, 2]}
        ]
    )
    assert "domain_id" in bad(domain_id=233)


def test_a_ros_joint_state_becomes_the_arms_joint_state() -> None:
    core = _core()
    names = ["elbow_joint", *[j for j in JOINTS if j != "elbow_joint"], "finger_joint"]
    pos = [1.0, 0.1, -1.5, 0.2, 0.3, 0.4, 0.02]
    key, msg = core.on_ros(0, JS_KEY, _ros_joint_state(names, pos), 99)
    assert key == f"hricell/{CELL}/robot/joint_state"
    assert isinstance(msg, JointState)
    assert msg.names == JOINTS  # the arm's, in the model's order; the gripper's dropped
    assert msg.position_rad == (0.1, -1.5, 1.0, 0.2, 0.3, 0.4)
    assert msg.stamp_ns == 1_700_000_000_5  # the header's
    s = _shipped()
    received = msgspec.structs.replace(
        s, subscribe=(msgspec.structs.replace(s.subscribe[0], stamp="received"), *s.subscribe[1:])
    )
    assert (
        BridgeCore(received, CELL, WIRE, ARM)
        .on_ros(0, JS_KEY, _ros_joint_state(names, pos), 99)[1]
        .stamp_ns
        == 99
    )
    assert core.counts["ros_in"] == 1


@pytest.mark.parametrize(
    ("key", "payload", "why"),
    [
        (_key("/joint_states", "std_msgs/msg/Float64"), b"", "type std_msgs::msg::dds_::Float64_"),
        (JS_KEY.replace("RIHS01_", "RIHS01_f"), b"", "type hash"),
        (JS_KEY, b"\x00\x01\x00\x00\x05", "not its CDR"),
        (JS_KEY, _ros_joint_state(list(JOINTS[:5]), [0.0] * 5), "missing"),
        (JS_KEY, _ros_joint_state(list(JOINTS), [0.0] * 5), "position_rad has 5 entries"),
        (JS_KEY, _ros_joint_state(list(JOINTS), [0.0] * 5 + [float("nan")]), "finite"),
    ],
)
def test_bad_ros_samples_are_refused_with_a_reason(key: str, payload: bytes, why: str) -> None:
    with pytest.raises(BridgeInputError, match=why):
        _core().on_ros(0, key, payload, 1)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_no_payload_gets_past_the_bridge_but_as_a_refusal(data: bytes) -> None:
    core = _core()
    for i, t in enumerate(core.settings.subscribe):
        try:
            core.on_ros(i, _key(t.topic, t.type), data, 1)
        except BridgeInputError:
            pass


def _image(enc: str, data: bytes, width: int, height: int, step: int, big: int = 0) -> bytes:
    t = WIRE.store.types
    msg = t["sensor_msgs/msg/Image"](
        header=CONV.header(5, "cam"), height=height, width=width, encoding=enc,
        is_bigendian=big, step=step, data=np.frombuffer(data, dtype=np.uint8),
    )  # fmt: skip
    return WIRE.encode("sensor_msgs/msg/Image", msg)


def test_ros_images_become_camera_streams_and_bad_ones_are_refused() -> None:
    core = _core()
    idx = {t.topic: i for i, t in enumerate(core.settings.subscribe)}
    depth, rgb = "/camera/camera/depth/image_rect_raw", "/camera/camera/color/image_raw"
    dkey, ckey = _key(depth, "sensor_msgs/msg/Image"), _key(rgb, "sensor_msgs/msg/Image")
    mm = np.arange(6, dtype="<u2").reshape(2, 3)
    key, img = core.on_ros(idx[depth], dkey, _image("16UC1", mm.tobytes(), 3, 2, 6), 1)
    assert key.endswith("camera/realsense/depth") and img.data == mm.tobytes()  # type: ignore[attr-defined]
    _, img = core.on_ros(idx[rgb], ckey, _image("rgb8", bytes(range(18)), 3, 2, 9), 1)
    assert img.encoding == "rgb8" and img.step == 9  # type: ignore[attr-defined]
    for which, payload, why in (
        (depth, _image("bgr8", bytes(18), 3, 2, 9), "on a depth stream"),
        (rgb, _image("16UC1", bytes(12), 3, 2, 6), "is depth"),
        (rgb, _image("yuv422", bytes(12), 3, 2, 6), "the cell takes"),
        (depth, _image("16UC1", bytes(12), 3, 2, 6, big=1), "little-endian"),
        (depth, _image("16UC1", bytes(10), 3, 2, 6), "data has 10 B"),
    ):
        with pytest.raises(BridgeInputError, match=why):
            core.on_ros(idx[which], _key(which, "sensor_msgs/msg/Image"), payload, 1)


def test_the_override_goes_out_per_decision_and_zero_once_it_is_stale() -> None:
    core = _core()
    s = core.settings
    f64 = next(i for i, t in enumerate(s.publish) if t.type == "std_msgs/msg/Float64")
    now = time.time_ns()
    # nothing from the supervisor yet: 0 at every tick
    zeros = [o for o in core.tick(now) if o.index == f64]
    assert [WIRE.decode("std_msgs/msg/Float64", o.payload).data for o in zeros] == [0.0]
    key = f"hricell/{CELL}/safety/speed_override"
    for scale, stop, want in ((0.4, False, 0.4), (0.0, True, 0.0), (1.0, False, 1.0)):
        ov = SpeedOverride(stamp_ns=now, scale=scale, stop=stop, seq=1)
        outs = [o for o in core.on_cell(key, ov, now) if o.index == f64]
        assert [WIRE.decode("std_msgs/msg/Float64", o.payload).data for o in outs] == [want]
    assert not [o for o in core.tick(now + 100_000_000) if o.index == f64]  # fresh: no zero
    later = now + int(s.override_deadline_s * 1e9) + 1
    zeros = [o for o in core.tick(later) if o.index == f64]
    assert [WIRE.decode("std_msgs/msg/Float64", o.payload).data for o in zeros] == [0.0]


def test_diagnostics_say_the_safety_state_and_each_services_health() -> None:
    core = _core()
    diag = next(i for i, t in enumerate(core.settings.publish) if t.topic == "/diagnostics")
    now = time.time_ns()
    health = HealthSummary(
        stamp_ns=now,
        all_healthy=False,
        services=(
            ServiceHealth(
                service="safety", healthy=True, status="ok", age_s=0.2, restarts=0, rejected_total=0
            ),
            ServiceHealth(
                service="people",
                healthy=False,
                status="stale",
                age_s=3.0,
                restarts=1,
                rejected_total=0,
            ),
        ),
    )
    assert core.on_cell(f"hricell/{CELL}/monitor/health", health, now) == []

    def level_at(ov: SpeedOverride, t: int) -> list[Any]:
        outs = [
            o
            for o in core.on_cell(f"hricell/{CELL}/safety/speed_override", ov, t)
            if o.index == diag
        ]
        return [WIRE.decode("diagnostic_msgs/msg/DiagnosticArray", o.payload) for o in outs]

    first = level_at(SpeedOverride(stamp_ns=now, scale=0.5, stop=False, seq=1, reason="near"), now)
    assert [s.level for s in first[0].status] == [1, 0, 2]  # WARN slowed; ok; stale
    assert "slowed to 0.50: near" in first[0].status[0].message
    # same level within the period: nothing; a change of level: at once
    assert level_at(SpeedOverride(stamp_ns=now, scale=0.6, stop=False, seq=2), now + 1) == []
    stop = level_at(SpeedOverride(stamp_ns=now, scale=0.0, stop=True, seq=3, reason="x"), now + 2)
    assert stop[0].status[0].level == 2


def test_tf_and_markers_are_the_arm_at_its_joint_state() -> None:
    core = _core()
    q = (0.3, -1.2, 1.1, 0.0, 0.5, 0.0)
    js = JointState(stamp_ns=7, names=JOINTS, position_rad=q)
    outs = core.on_cell(f"hricell/{CELL}/robot/joint_state", js, 7)
    topics = {core.settings.publish[o.index].topic: o for o in outs}
    tf = WIRE.decode("tf2_msgs/msg/TFMessage", topics["/tf"].payload)
    frames = ARM.fk_all(np.array(q))
    tool = next(t for t in tf.transforms if t.child_frame_id == "hricell_tool")
    assert tool.header.frame_id == "hricell_base"
    got = [tool.transform.translation.x, tool.transform.translation.y, tool.transform.translation.z]
    assert np.allclose(got, frames["tool"][:3, 3], atol=1e-9)
    caps = WIRE.decode(
        "visualization_msgs/msg/MarkerArray", topics["/hricell/robot_capsules"].payload
    )
    assert len(caps.markers) == 3 * len(ARM.config.capsules)
    people = Skeletons(
        stamp_ns=7, frame_id="base",
        people=(Person(track_id=4, joints=(
            SkeletonJoint(name="spine_base", position_m=(1.0, 0.0, 1.0), confidence=1.0),
            SkeletonJoint(name="spine_shoulder", position_m=(1.0, 0.0, 1.4), confidence=1.0),
        )),),
    )  # fmt: skip
    out = core.on_cell(f"hricell/{CELL}/human/skeletons", people, 7)
    markers = WIRE.decode("visualization_msgs/msg/MarkerArray", out[0].payload).markers
    assert [m.action for m in markers] == [3, 0, 0]  # everyone's old markers cleared first
    assert len(markers[1].points) == 2 and len(markers[2].points) == 2  # joints; one bone


def test_static_transforms_go_out_once_unprefixed() -> None:
    core = _core()
    idx = next(i for i, t in enumerate(core.settings.publish) if t.topic == "/tf_static")
    outs = [o for o in core.tick(1) if o.index == idx]
    tf = WIRE.decode("tf2_msgs/msg/TFMessage", outs[0].payload)
    assert [(t.header.frame_id, t.child_frame_id) for t in tf.transforms] == [
        ("base_link", "hricell_base"),
        ("hricell_base", "hricell_kinect"),
    ]
    assert not [o for o in core.tick(2) if o.index == idx]


def test_a_secured_cells_bridge_writes_only_its_streams_and_ros_nodes_only_the_domain(
    write_config: Callable[..., Path],
) -> None:
    cfg = write_config(
        """
        [cell]
        id = "sc"
        [security]
        certs = "certs"
        [[hosts]]
        name = "cellpc"
        services = ["safety", "ros2"]
        [hosts.router]
        listen = ["tls/127.0.0.1:PORT"]
        [services.safety]
        kind = "safety_supervisor"
        [services.ros2]
        kind = "ros2_bridge"
        domain_id = 7
        """.replace("PORT", str(free_port()))
    )
    cell = load_cell_config(cfg)
    acl = cell_access_control(cell)
    sec = cell.security
    assert sec is not None
    bridge, ros = sec.common_name("sc", "ros2"), sec.common_name("sc", "ros2_nodes")
    assert may_publish(acl, bridge, "hricell/sc/robot/joint_state")
    assert may_publish(acl, bridge, "hricell/sc/camera/front/depth")
    assert not may_publish(acl, bridge, "hricell/sc/safety/speed_override")
    assert not may_publish(acl, bridge, "hricell/sc/human/skeletons")
    speed = "7/hricell/speed_scaling/std_msgs::msg::dds_::Float64_/H"
    for who in (bridge, ros):
        assert may_publish(acl, who, speed)
        assert not may_publish(acl, who, "0/joint_states/T/H")  # another domain
    for key in ("hricell/sc/robot/joint_state", "hricell/sc/ar/command", "hricell/sc/health/ros2"):
        assert not may_publish(acl, ros, key)  # a ROS node reaches the cell only via the bridge
    assert "ros2_nodes" in {i.name for i in cell_identities(cell)}  # `hricell certs` issues it
    # zenoh takes the generated rules (the domain's keys, its verbatim @ chunks)
    make_cell_certs(cell, cell.certs_dir(), dt.datetime(2026, 1, 1, tzinfo=dt.UTC))
    bus = router_bus_config(cell, cell.host("cellpc"))
    zc = zenoh.Config()
    for path, value in bus.zenoh_json5().items():
        zc.insert_json5(path, value)
    zenoh.open(zc).close()
    # its peers' identity may not be a service's name
    clash = cfg.read_text().replace("domain_id = 7", 'domain_id = 7\nros_identity = "safety"')
    with pytest.raises(ConfigError, match=r"services\.ros2: identity 'safety'"):
        load_cell_config(write_config(clash, "clash.toml"))


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_any_message_the_cell_side_decodes_makes_ros_samples_that_decode(
    data: st.DataObject,
) -> None:
    """The cell side's fuzz (the generic one, tests/faults/test_fuzz.py, runs on an
    in-memory bus the bridge cannot use): bad payloads made from a valid message of each
    stream the bridge takes; whatever the bus's codec accepts of them, the core turns
    into ROS samples that rosbags decodes as their topics' types, and nothing raises."""
    arm = ArmModel.from_config(load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml"))
    core = BridgeCore(_shipped(), CELL, WIRE, arm)  # the seeds' joints are this arm's
    codec = Codec()
    now = time.time_ns()
    for key, msg_type in core.cell_inputs().items():
        valid = fuzz_seed(msg_type, now, data.draw(st.floats(0.0, 6.28)))
        for payload in (
            Payload("valid", "", codec.encode(valid), ""),
            *(data.draw(bad_payloads(valid)) for _ in range(5)),
        ):
            try:
                msg = codec.decode(payload.data, msg_type)
            except (msgspec.DecodeError, msgspec.ValidationError, ValueError):
                continue  # the bus refuses it before the bridge sees it
            for out in [*core.on_cell(key, msg, now), *core.tick(now)]:
                t = core.settings.publish[out.index].type
                WIRE.decode(t, out.payload)
