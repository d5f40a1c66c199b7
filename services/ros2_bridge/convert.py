"""Conversions between hricell's messages and ROS 2's (rosbags message objects).

Which (cell stream, ROS type) pairs exist in each direction is ``mappings.INBOUND`` and
``mappings.OUTBOUND``; a mapping outside them is refused at config load. Every inbound
conversion validates through hricell's own message types, so a ROS message that would
make a bad hricell message (lengths that differ, NaN, an unknown image encoding) raises
``ValueError`` with the field, and the bridge refuses and counts it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bus.messages import (
    CameraInfo,
    FoxgloveTime,
    HealthSummary,
    JointState,
    RawImage,
    Skeletons,
    SpeedOverride,
)
from kinematics.body import BONES
from kinematics.capsules import CapsuleSet
from kinematics.transforms import matrix_to_quaternion_xyzw, z_to_quaternion_xyzw

__all__ = ["RosConverter"]

# ROS image encodings (sensor_msgs/image_encodings.hpp) the cell's streams take.
_ROS_ENCODINGS = {"mono8", "mono16", "16UC1", "32FC1", "rgb8", "bgr8"}


def _stamp_ns(header: Any) -> int:
    sec, nsec = int(header.stamp.sec), int(header.stamp.nanosec)
    if sec < 0 or not 0 <= nsec < 1_000_000_000:
        raise ValueError(f"header.stamp = {sec} s {nsec} ns: not a time")
    return sec * 1_000_000_000 + nsec


class RosConverter:
    """Builds and reads rosbags message objects of one typestore.

    Args:
        store: A rosbags typestore (``bus.rmw_zenoh.RosWire().store``).
        frame_prefix: Put before every frame name hricell sends (``hricell_``, when the
            ROS side has frames of the same names).
    """

    def __init__(self, store: Any, frame_prefix: str = "") -> None:
        self.t = store.types
        self.prefix = frame_prefix
        self._caps: Any = None  # the capsule markers, built once (capsules_to_markers)
        self._caps_key: tuple[str, tuple[str, ...]] | None = None

    # --- small builders ---------------------------------------------------------------
    def header(self, stamp_ns: int, frame_id: str) -> Any:
        """``std_msgs/Header`` at ``stamp_ns`` in ``frame_id`` (prefixed)."""
        t = self.t
        stamp = t["builtin_interfaces/msg/Time"](
            sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
        )
        return t["std_msgs/msg/Header"](
            stamp=stamp, frame_id=self.prefix + frame_id if frame_id else ""
        )

    def _point(self, p: Any) -> Any:
        return self.t["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2]))

    def _transform(self, xyz: Any, q_xyzw: Any) -> Any:
        t = self.t
        return t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](
                x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])
            ),
            rotation=t["geometry_msgs/msg/Quaternion"](
                x=float(q_xyzw[0]), y=float(q_xyzw[1]), z=float(q_xyzw[2]), w=float(q_xyzw[3])
            ),
        )

    def transform_stamped(
        self, stamp_ns: int, parent: str, child: str, xyz: Any, q_xyzw: Any, prefixed: bool = True
    ) -> Any:
        """``geometry_msgs/TransformStamped`` ``parent_T_child`` (the frame names
        prefixed, or as given: the configured static transforms name ROS frames too)."""
        p = self.prefix if prefixed else ""
        header = self.header(stamp_ns, "")
        header.frame_id = p + parent
        return self.t["geometry_msgs/msg/TransformStamped"](
            header=header,
            child_frame_id=p + child,
            transform=self._transform(xyz, q_xyzw),
        )

    # --- ROS -> cell ------------------------------------------------------------------
    def joint_state_from_ros(
        self, msg: Any, stamp_ns: int | None = None, names: tuple[str, ...] = ()
    ) -> JointState:
        """``sensor_msgs/JointState`` -> ``JointState``.

        Args:
            msg: The ROS message.
            stamp_ns: Stamp to give it; ``None``: the header's.
            names: Keep only these joints, in this order (a ROS driver's joint states
                often carry a gripper's too); () keeps every joint.

        Raises:
            ValueError: A named joint missing, lengths that differ, non-finite values.
        """
        stamp = _stamp_ns(msg.header) if stamp_ns is None else stamp_ns
        all_names = tuple(str(n) for n in msg.name)
        pos, vel, eff = list(msg.position), list(msg.velocity), list(msg.effort)
        if names and names != all_names:
            missing = [n for n in names if n not in all_names]
            if missing:
                raise ValueError(f"name: {missing} missing from {list(all_names)}")
            if len(pos) != len(all_names):
                raise ValueError(f"position has {len(pos)} entries for {len(all_names)} names")
            idx = [all_names.index(n) for n in names]
            pos = [pos[i] for i in idx]
            vel = [vel[i] for i in idx] if len(vel) == len(all_names) else []
            eff = [eff[i] for i in idx] if len(eff) == len(all_names) else []
            all_names = names
        return JointState(
            stamp_ns=stamp,
            frame_id=str(msg.header.frame_id),
            names=all_names,
            position_rad=tuple(float(v) for v in pos),
            velocity_rad_s=tuple(float(v) for v in vel),
            effort_nm=tuple(float(v) for v in eff),
        )

    def image_from_ros(self, msg: Any, stamp_ns: int | None, depth: bool) -> RawImage:
        """``sensor_msgs/Image`` -> ``RawImage``; a depth image becomes 16UC1 mm (a
        32FC1 one in metres is converted, NaN and out-of-range to 0 = no data).

        Raises:
            ValueError: A big-endian or unknown encoding, a colour image on a depth
                stream, sizes that do not add up.
        """
        stamp = _stamp_ns(msg.header) if stamp_ns is None else stamp_ns
        enc = str(msg.encoding)
        if enc not in _ROS_ENCODINGS:
            raise ValueError(f"encoding {enc!r}: the cell takes {sorted(_ROS_ENCODINGS)}")
        if int(msg.is_bigendian):
            raise ValueError("is_bigendian = 1: the cell's images are little-endian")
        data = np.asarray(msg.data, dtype=np.uint8).tobytes()
        width, height, step = int(msg.width), int(msg.height), int(msg.step)
        if depth:
            if enc == "32FC1":
                if len(data) != step * height or step < 4 * width:
                    raise ValueError(f"data has {len(data)} B, expected step * height")
                rows = np.frombuffer(data, dtype="<f4").reshape(height, step // 4)[:, :width]
                mm = np.where(np.isfinite(rows) & (rows > 0) & (rows < 65.535), rows * 1000, 0)
                data, enc, step = mm.astype("<u2").tobytes(), "16UC1", 2 * width
            elif enc == "mono16":
                enc = "16UC1"
            elif enc != "16UC1":
                raise ValueError(f"encoding {enc!r} on a depth stream: 16UC1 (mm) or 32FC1 (m)")
        elif enc in ("16UC1", "32FC1"):
            raise ValueError(f"encoding {enc!r} is depth, mapped to a colour stream")
        return RawImage(
            stamp_ns=stamp,
            frame_id=str(msg.header.frame_id),
            timestamp=FoxgloveTime.from_ns(stamp),
            width=width,
            height=height,
            encoding=enc,  # type: ignore[arg-type]
            step=step,
            data=data,
        )

    def camera_info_from_ros(self, msg: Any, stamp_ns: int | None) -> CameraInfo:
        """``sensor_msgs/CameraInfo`` -> ``CameraInfo``.

        Raises:
            ValueError: An unknown distortion model, bad matrices.
        """
        stamp = _stamp_ns(msg.header) if stamp_ns is None else stamp_ns
        model = str(msg.distortion_model)
        if model not in ("plumb_bob", "rational_polynomial", ""):
            raise ValueError(f"distortion_model {model!r}: plumb_bob or rational_polynomial")
        return CameraInfo(
            stamp_ns=stamp,
            frame_id=str(msg.header.frame_id),
            timestamp=FoxgloveTime.from_ns(stamp),
            width=int(msg.width),
            height=int(msg.height),
            distortion_model=model,  # type: ignore[arg-type]
            D=tuple(float(v) for v in msg.d),
            K=tuple(float(v) for v in msg.k),
            R=tuple(float(v) for v in msg.r),
            P=tuple(float(v) for v in msg.p),
        )

    # --- cell -> ROS ------------------------------------------------------------------
    def joint_state_to_ros(self, js: JointState) -> Any:
        """``JointState`` -> ``sensor_msgs/JointState``."""
        return self.t["sensor_msgs/msg/JointState"](
            header=self.header(js.stamp_ns, js.frame_id),
            name=list(js.names),
            position=np.array(js.position_rad, dtype=np.float64),
            velocity=np.array(js.velocity_rad_s, dtype=np.float64),
            effort=np.array(js.effort_nm, dtype=np.float64),
        )

    def override_to_ros(self, ov: SpeedOverride | None) -> Any:
        """The speed override as ``std_msgs/Float64`` (0 for a stop or none)."""
        scale = 0.0 if ov is None or ov.stop else float(ov.scale)
        return self.t["std_msgs/msg/Float64"](data=scale)

    def tf_message(self, transforms: list[Any]) -> Any:
        """``tf2_msgs/TFMessage`` of ``transforms``."""
        return self.t["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def frames_to_tf(self, stamp_ns: int, base: str, frames: dict[str, Any]) -> Any:
        """``base_T_frame`` 4x4s as ``/tf`` (each frame a child of ``base``)."""
        out = [
            self.transform_stamped(
                stamp_ns, base, name, t[:3, 3], matrix_to_quaternion_xyzw(t[:3, :3])
            )
            for name, t in frames.items()
            if name != base
        ]
        return self.tf_message(out)

    def _marker(self, stamp_ns: int, frame: str, ns: str, mid: int, kind: int, **kw: Any) -> Any:
        t = self.t
        pose = kw.pop("pose", None) or t["geometry_msgs/msg/Pose"](
            position=self._point((0.0, 0.0, 0.0)),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        )
        r, g, b, a = kw.pop("rgba")
        sx, sy, sz = kw.pop("scale")
        return t["visualization_msgs/msg/Marker"](
            header=self.header(stamp_ns, frame),
            ns=ns,
            id=mid,
            type=kind,
            action=0,
            pose=pose,
            scale=t["geometry_msgs/msg/Vector3"](x=sx, y=sy, z=sz),
            color=t["std_msgs/msg/ColorRGBA"](r=r, g=g, b=b, a=a),
            lifetime=t["builtin_interfaces/msg/Duration"](sec=0, nanosec=500_000_000),
            frame_locked=False,
            points=kw.pop("points", []),
            colors=[],
            texture_resource="",
            texture=t["sensor_msgs/msg/CompressedImage"](
                header=self.header(0, ""), format="", data=np.zeros(0, dtype=np.uint8)
            ),
            uv_coordinates=[],
            text="",
            mesh_resource="",
            mesh_file=t["visualization_msgs/msg/MeshFile"](
                filename="", data=np.zeros(0, dtype=np.uint8)
            ),
            mesh_use_embedded_materials=False,
        )

    def _delete_all(self, stamp_ns: int, frame: str, ns: str) -> Any:
        m = self._marker(
            stamp_ns, frame, ns, 0, 0, rgba=(0.0, 0.0, 0.0, 0.0), scale=(1.0, 1.0, 1.0)
        )
        m.action = 3  # DELETEALL in ns: people who left disappear
        return m

    def skeletons_to_markers(self, msg: Skeletons) -> Any:
        """Each person's joints (a sphere list) and bones (a line list), in the
        message's frame; markers live 0.5 s, so a lost track fades out."""
        M = self.t["visualization_msgs/msg/Marker"]
        markers = [self._delete_all(msg.stamp_ns, msg.frame_id, "people")]
        for person in msg.people:
            joints = {str(j.name): j.position_m for j in person.joints}
            markers.append(
                self._marker(
                    msg.stamp_ns,
                    msg.frame_id,
                    "people",
                    2 * person.track_id,
                    M.SPHERE_LIST,
                    points=[self._point(p) for p in joints.values()],
                    rgba=(0.82, 0.35, 0.24, 1.0),
                    scale=(0.06, 0.06, 0.06),
                )
            )
            bones = [
                self._point(joints[n])
                for _, a, b, _ in BONES
                if a in joints and b in joints
                for n in (a, b)
            ]
            markers.append(
                self._marker(
                    msg.stamp_ns,
                    msg.frame_id,
                    "people",
                    2 * person.track_id + 1,
                    M.LINE_LIST,
                    points=bones,
                    rgba=(0.82, 0.35, 0.24, 1.0),
                    scale=(0.03, 0.0, 0.0),
                )
            )
        return self.t["visualization_msgs/msg/MarkerArray"](markers=markers)

    def capsules_to_markers(self, stamp_ns: int, frame: str, caps: CapsuleSet) -> Any:
        """The robot's link capsules: two end spheres and a cylinder each.

        The markers are built once and then only moved: building two dozen rosbags
        markers costs more than serializing them, and the arm's capsules keep their
        names and sizes.
        """
        M = self.t["visualization_msgs/msg/Marker"]
        key = (frame, caps.names)
        if self._caps_key != key:
            rgba = (0.94, 0.78, 0.0, 0.6)
            markers = []
            for name in caps.names:
                ns = f"robot_capsules/{name}"
                for k, kind in ((1, M.SPHERE), (2, M.SPHERE), (0, M.CYLINDER)):
                    markers.append(
                        self._marker(stamp_ns, frame, ns, k, kind, rgba=rgba, scale=(1.0, 1.0, 1.0))
                    )
            self._caps = self.t["visualization_msgs/msg/MarkerArray"](markers=markers)
            self._caps_key = key
        sec, nsec = stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000
        for i in range(len(caps.names)):
            p0, p1, r = caps.p0[i], caps.p1[i], float(caps.radius[i])
            axis = p1 - p0
            length = float(np.linalg.norm(axis))
            q = z_to_quaternion_xyzw(axis / length) if length > 1e-9 else (0.0, 0.0, 0.0, 1.0)
            for m, p, rot, sz in (
                (self._caps.markers[3 * i], p0, (0.0, 0.0, 0.0, 1.0), 2 * r),
                (self._caps.markers[3 * i + 1], p1, (0.0, 0.0, 0.0, 1.0), 2 * r),
                (self._caps.markers[3 * i + 2], (p0 + p1) / 2, q, length),
            ):
                m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
                pos, o, sc = m.pose.position, m.pose.orientation, m.scale
                pos.x, pos.y, pos.z = float(p[0]), float(p[1]), float(p[2])
                o.x, o.y, o.z, o.w = rot
                sc.x, sc.y, sc.z = 2 * r, 2 * r, sz
        return self._caps

    def _pose(self, p: Any, q_xyzw: Any) -> Any:
        return self.t["geometry_msgs/msg/Pose"](
            position=self._point(p),
            orientation=self.t["geometry_msgs/msg/Quaternion"](
                x=float(q_xyzw[0]), y=float(q_xyzw[1]), z=float(q_xyzw[2]), w=float(q_xyzw[3])
            ),
        )

    @staticmethod
    def safety_level(ov: SpeedOverride | None, stale: bool) -> int:
        """The safety status's ``DiagnosticStatus`` level: 0 OK (full speed), 1 WARN
        (slowed), 2 ERROR (stopped, or no fresh override)."""
        if ov is None or stale or ov.stop:
            return 2
        return 1 if ov.scale < 1.0 else 0

    def diagnostics(
        self, stamp_ns: int, ov: SpeedOverride | None, stale: bool, health: HealthSummary | None
    ) -> Any:
        """``diagnostic_msgs/DiagnosticArray``: the supervisor's decision (OK at full
        speed, WARN slowed, ERROR stopped or stale) and each service's health."""
        t = self.t
        S, KV = t["diagnostic_msgs/msg/DiagnosticStatus"], t["diagnostic_msgs/msg/KeyValue"]
        level = self.safety_level(ov, stale)
        if ov is None or stale:
            text = "no speed override within the deadline: robot told to stop"
        elif ov.stop:
            text = f"protective stop: {ov.reason}"
        elif ov.scale < 1.0:
            text = f"slowed to {ov.scale:.2f}: {ov.reason}"
        else:
            text = "full speed"
        values = []
        if ov is not None:
            values = [
                KV(key="scale", value=f"{ov.scale:.4f}"),
                KV(key="stop", value=str(ov.stop).lower()),
                KV(key="seq", value=str(ov.seq)),
            ]
            if ov.separation_m is not None:
                values.append(KV(key="separation_m", value=f"{ov.separation_m:.3f}"))
            if ov.protective_distance_m is not None:
                values.append(
                    KV(key="protective_distance_m", value=f"{ov.protective_distance_m:.3f}")
                )
        status = [
            S(
                level=level,
                name="hricell: speed and separation",
                message=text,
                hardware_id="",
                values=values,
            )
        ]
        if health is not None:
            for svc in health.services:
                lvl = S.OK if svc.healthy else S.WARN if svc.status == "degraded" else S.ERROR
                status.append(
                    S(
                        level=lvl,
                        name=f"hricell: {svc.service}",
                        message=f"{svc.status}, heartbeat {svc.age_s:.1f} s ago",
                        hardware_id="",
                        values=[KV(key="restarts", value=str(svc.restarts))],
                    )
                )
        return t["diagnostic_msgs/msg/DiagnosticArray"](
            header=self.header(stamp_ns, ""), status=status
        )
