"""The shipped ROS 2 cell (configs/ros2_cell.toml) as OS processes over zenoh, with a ROS
2 client that shares no code with the bridge: a plain zenoh session that writes and reads
rmw_zenoh's documented formats itself (the key expressions and token layout of
rmw_zenoh's docs/design.md, the attachment as three zenoh-ext fields) and rosbags for
every CDR payload. It publishes /joint_states as a ROS arm driver would; the supervisor
guards with them and the override comes back at the supervisor's rate; /tf, /tf_static
(as a late joiner), markers and diagnostics decode; discovery lists the bridge's topics;
a publisher of the wrong type is refused and counted."""

from __future__ import annotations

import re
import struct
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags is not installed (pip install 'hricell[ros2]')")

import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_typestore

from bus import ZenohBus
from bus.messages import CameraInfo, Heartbeat, RawImage, SpeedOverride

from ..conftest import launched_cell, wait_until
from .conftest import shipped_cell

STORE = get_typestore(Stores.ROS2_KILTED)  # the client's distro; the types agree with Jazzy's
JOINTS = (
    "shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
    "wrist_1_joint", "wrist_2_joint", "wrist_3_joint",
)  # fmt: skip


def _ros_type(dds: str) -> str:
    """``sensor_msgs::msg::dds_::JointState_`` -> ``sensor_msgs/msg/JointState``."""
    m = re.fullmatch(r"(\w+)::msg::dds_::(\w+)_", dds)
    assert m, dds
    return f"{m[1]}/msg/{m[2]}"


def _joint_state(stamp_ns: int) -> Any:
    t = STORE.types
    return t["sensor_msgs/msg/JointState"](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](
                sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
            ),
            frame_id="base_link",
        ),
        # the arm's joints out of order and a gripper's: the bridge keeps the arm's
        name=["elbow_joint", *[j for j in JOINTS if j != "elbow_joint"], "finger_joint"],
        position=np.array([1.0, 0.0, -1.5, 0.0, 0.0, 0.0, 0.02]),
        velocity=np.zeros(7),
        effort=np.zeros(0),
    )


@pytest.mark.timeout(300)
def test_a_ros2_client_joins_the_cell_through_the_bridge(
    tmp_path: Path, port: int, shared_data: Path, client_bus: object
) -> None:
    cfg = shipped_cell("ros2_cell.toml", tmp_path, port, 7447, shared_data)

    lock = threading.Lock()
    received: dict[str, list[tuple[float, Any, bytes]]] = defaultdict(list)
    sent_stamps: list[int] = []
    heartbeats: dict[str, Heartbeat] = {}
    overrides: list[SpeedOverride] = []

    def keep_override(m: SpeedOverride) -> None:
        with lock:
            overrides.append(m)

    zc = zenoh.Config()
    zc.insert_json5("mode", '"peer"')
    zc.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
    zc.insert_json5("scouting/multicast/enabled", "false")
    with launched_cell(cfg, tmp_path / "logs", host="cellpc"):
        bus: ZenohBus = client_bus("ros1", f"tcp/127.0.0.1:{port}")  # type: ignore[operator]
        bus.subscribe(
            bus.key("health/*"), Heartbeat, lambda _k, h: heartbeats.__setitem__(h.service, h)
        )
        bus.subscribe(
            bus.key("safety/speed_override"), SpeedOverride, lambda _k, m: keep_override(m)
        )
        ros = zenoh.open(zc)
        try:

            def on_sample(s: zenoh.Sample) -> None:
                key = str(s.key_expr)
                att = s.attachment.to_bytes() if s.attachment is not None else b""
                with lock:
                    received[key].append((time.monotonic(), s.payload.to_bytes(), att))

            ros.declare_subscriber("0/**", on_sample)
            wait_until(lambda: {"safety", "ros2", "people"} <= set(heartbeats), 150, "services up")

            # discovery: rmw_zenoh's tokens for the bridge's node and each of its topics
            mine: list[list[str]] = []

            def discovered() -> bool:
                replies = ros.liveliness().get("@ros2_lv/0/**")
                tokens = [str(r.ok.key_expr) for r in replies if r.ok]
                mine[:] = [t.split("/") for t in tokens if t.split("/")[8:9] == ["hricell_bridge"]]
                return len(mine) == 11  # the node, six publishers, four subscriptions

            wait_until(discovered, 30, "the bridge's eleven discovery tokens")
            assert {p[5] for p in mine} == {"NN", "MP", "MS"}
            pubs = {p[9].replace("%", "/"): p for p in mine if p[5] == "MP"}
            assert set(pubs) == {
                "/hricell/speed_scaling", "/diagnostics", "/tf", "/tf_static",
                "/hricell/people", "/hricell/robot_capsules",
            }  # fmt: skip
            subs = {p[9].replace("%", "/"): p for p in mine if p[5] == "MS"}
            assert set(subs) == {
                "/joint_states", "/camera/camera/depth/image_rect_raw",
                "/camera/camera/depth/camera_info", "/camera/camera/color/image_raw",
            }  # fmt: skip
            js_hash = str(STORE.hash_rihs01("sensor_msgs/msg/JointState"))
            assert subs["/joint_states"][10:12] == ["sensor_msgs::msg::dds_::JointState_", js_hash]
            assert pubs["/tf_static"][12].split(":")[1] == "1"  # transient local
            assert pubs["/hricell/people"][12].split(":")[0] == "2"  # best effort

            # a ROS arm driver: /joint_states at 125 Hz with rmw_zenoh's attachment
            js_key = f"0/joint_states/sensor_msgs::msg::dds_::JointState_/{js_hash}"
            pub = ros.declare_publisher(js_key)
            gid = bytes(range(16))
            stop = threading.Event()

            def drive() -> None:
                seq = 0
                while not stop.is_set():
                    seq += 1
                    now = time.time_ns()
                    cdr = bytes(
                        STORE.serialize_cdr(_joint_state(now), "sensor_msgs/msg/JointState")
                    )
                    att = struct.pack("<qqB", seq, now, 16) + gid
                    pub.put(cdr, attachment=att)
                    with lock:
                        sent_stamps.append(now)
                    time.sleep(0.008)

            driver = threading.Thread(target=drive, daemon=True)
            driver.start()
            try:
                # the supervisor decides on the ROS arm's joint state
                wait_until(
                    lambda: any(
                        o.joint_state_stamp_ns in set(sent_stamps) for o in overrides[-50:]
                    ),
                    60,
                    "an override decided on the ROS client's joint state",
                )
                with lock:
                    for k in list(received):
                        received[k].clear()
                    n0 = len(overrides)
                time.sleep(2.0)
                with lock:
                    got = {k: list(v) for k, v in received.items()}
                    decisions = len(overrides) - n0
            finally:
                stop.set()
                driver.join(5)

            speed = [k for k in got if k.startswith("0/hricell/speed_scaling/")]
            assert len(speed) == 1
            on_ros = len(got[speed[0]])
            print(f"in 2 s: {decisions} supervisor decisions, {on_ros} overrides on ROS")
            # each decision forwarded once (a sample in flight at either end of the window)
            assert decisions > 100 and abs(on_ros - decisions) <= 3

            # every sample the bridge published decodes with rosbags, as its key's type
            decoded: dict[str, list[Any]] = defaultdict(list)
            for key, samples in got.items():
                if key.startswith("0/joint_states/"):
                    continue  # the client's own
                topic, dds, h = key.rsplit("/", 2)
                rt = _ros_type(dds)
                assert h == str(STORE.hash_rihs01(rt)), key
                for _t, payload, att in samples:
                    decoded[topic].append(STORE.deserialize_cdr(payload, rt))
                    seq, stamp = struct.unpack_from("<qq", att)
                    assert att[16] == 16 and len(att) == 33 and seq >= 1 and stamp > 0
            assert {"0/hricell/speed_scaling", "0/tf", "0/diagnostics", "0/hricell/people",
                    "0/hricell/robot_capsules"} <= set(decoded)  # fmt: skip
            assert all(0.0 <= m.data <= 1.0 for m in decoded["0/hricell/speed_scaling"])
            frames = {t.child_frame_id for m in decoded["0/tf"] for t in m.transforms}
            assert "hricell_tool" in frames and all(f.startswith("hricell_") for f in frames)
            assert decoded["0/diagnostics"][-1].status[0].name == "hricell: speed and separation"
            assert any(len(m.markers) > 1 for m in decoded["0/hricell/people"])

            # /tf_static reaches a late joiner from the publisher's cache
            late: list[Any] = []
            static_key = (
                "0/tf_static/tf2_msgs::msg::dds_::TFMessage_/"
                f"{STORE.hash_rihs01('tf2_msgs/msg/TFMessage')}"
            )
            sub = zenoh.ext.declare_advanced_subscriber(
                ros,
                static_key,
                lambda s: late.append(
                    STORE.deserialize_cdr(s.payload.to_bytes(), "tf2_msgs/msg/TFMessage")
                ),
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
            )
            wait_until(lambda: bool(late), 10, "/tf_static from the cache")
            assert {t.child_frame_id for t in late[0].transforms} == {
                "hricell_base",
                "hricell_kinect",
            }
            sub.undeclare()

            # a ROS camera driver's depth image (32FC1 metres) and intrinsics reach the
            # cell's camera streams, as 16UC1 millimetres
            frames: list[RawImage] = []
            infos: list[CameraInfo] = []
            bus.subscribe(
                bus.key("camera/realsense/depth"), RawImage, lambda _k, m: frames.append(m)
            )
            bus.subscribe(
                bus.key("camera/realsense/camera_info"), CameraInfo, lambda _k, m: infos.append(m)
            )
            time.sleep(0.3)
            t = STORE.types
            stamp = time.time_ns()
            header = _joint_state(stamp).header
            depth_m = np.full((4, 6), 1.25, dtype="<f4")
            depth_m[0, 0] = np.nan
            image = t["sensor_msgs/msg/Image"](
                header=header, height=4, width=6, encoding="32FC1", is_bigendian=0, step=24,
                data=np.frombuffer(depth_m.tobytes(), dtype=np.uint8),
            )  # fmt: skip
            info = t["sensor_msgs/msg/CameraInfo"](
                header=header, height=4, width=6, distortion_model="plumb_bob",
                d=np.zeros(5), k=np.array([5.0, 0, 3, 0, 5.0, 2, 0, 0, 1]),
                r=np.eye(3).ravel(), p=np.array([5.0, 0, 3, 0, 0, 5.0, 2, 0, 0, 0, 1, 0]),
                binning_x=0, binning_y=0,
                roi=t["sensor_msgs/msg/RegionOfInterest"](
                    x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                ),
            )  # fmt: skip
            for topic, rt, msg in (
                ("camera/camera/depth/image_rect_raw", "sensor_msgs/msg/Image", image),
                ("camera/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo", info),
            ):
                dds = "::msg::dds_::".join(rt.split("/msg/")) + "_"
                key = f"0/{topic}/{dds}/{STORE.hash_rihs01(rt)}"
                ros.put(
                    key,
                    bytes(STORE.serialize_cdr(msg, rt)),
                    attachment=struct.pack("<qqB", 1, stamp, 16) + gid,
                )
            wait_until(lambda: bool(frames and infos), 10, "the ROS camera in the cell")
            assert frames[0].encoding == "16UC1" and frames[0].stamp_ns == stamp
            mm = np.frombuffer(frames[0].data, dtype="<u2").reshape(4, 6)
            assert mm[0, 0] == 0 and (mm.ravel()[1:] == 1250).all()
            assert infos[0].K[0] == 5.0 and infos[0].frame_id == "base_link"

            # a publisher of another type on /joint_states is refused and counted
            f64_hash = STORE.hash_rihs01("std_msgs/msg/Float64")
            f64 = f"0/joint_states/std_msgs::msg::dds_::Float64_/{f64_hash}"
            bad = bytes(
                STORE.serialize_cdr(
                    STORE.types["std_msgs/msg/Float64"](data=1.0), "std_msgs/msg/Float64"
                )
            )
            for _ in range(3):
                ros.put(f64, bad)
            wait_until(
                lambda: sum(heartbeats["ros2"].rejected.values()) >= 3, 10, "the bad type counted"
            )
            # and with the arm driver gone the supervisor stops: the bridge sends 0
            with lock:
                received[speed[0]].clear()
            time.sleep(1.0)
            with lock:
                last = [
                    STORE.deserialize_cdr(p, "std_msgs/msg/Float64").data
                    for _t, p, _a in received[speed[0]]
                ]
            assert last and last[-1] == 0.0
        finally:
            ros.close()
