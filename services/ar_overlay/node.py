"""AR overlay node: gestures, people, the robot and a camera in; virtual parts, their
events, the real parts and the overlay image out.

Inputs: ``human/gestures``, ``human/skeletons`` (held parts follow their hands),
the joint state (collisions and the envelope), ``safety/speed_override`` (the
envelope's colour and size, the status line), ``ar/command``, and the configured
camera's ``rgb`` and ``depth``. Outputs: ``ar/parts`` (on change and each second),
``ar/events``, ``ar/real_parts`` and ``camera/<name>/overlay_jpeg``; the overlay is
also served live as MJPEG on loopback when ``mjpeg_port`` is set. Placed parts
are saved to ``session_file`` after every change and loaded at start.
"""

from __future__ import annotations

import cv2
import numpy as np

from ar_overlay import ArSession, DrawnPart, OverlayRenderer, PartEvent, RealPartDetector
from bus import BaseBus, RawSample
from bus.codec import schema_of_encoding
from bus.messages import (
    ArCommand,
    ArEvent,
    ArPart,
    ArParts,
    CompressedImage,
    FoxgloveTime,
    GestureEvent,
    JointState,
    Message,
    RawImage,
    RealPartPose,
    RealParts,
    Skeletons,
    SpeedOverride,
)
from kinematics.arm_geometry import ArmGeometry
from kinematics.joint_history import JointHistory
from kinematics.robot_config import load_robot_config
from kinematics.transforms import invert_transform, matrix_to_quaternion_xyzw
from sensors.camera_frames import depth_m, rgb_pixels
from services.ar_overlay.mjpeg import MjpegServer
from services.ar_overlay.settings import ArOverlaySettings
from services.runtime.node import Node, Outputs, ServiceContext

__all__ = ["ArOverlayNode"]


def _event_msg(e: PartEvent) -> ArEvent:
    return ArEvent(
        stamp_ns=e.stamp_ns,
        frame_id="base",
        kind=e.kind,
        part_id=e.part_id,
        part=e.part,
        position_m=e.position_m,
        reason=e.reason,
    )


class ArOverlayNode(Node):
    """Runs the AR session and draws its overlay."""

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        super().__init__(ctx, bus)
        s: ArOverlaySettings = ctx.settings
        self.settings = s
        self.session = ArSession(s.session)
        self.session_file = ctx.resolve(s.session_file) if s.session_file else None
        if self.session_file is not None and self.session_file.exists():
            # A bad file stops the service at start (ValueError names file and field).
            self.session.load_json(self.session_file.read_text(), str(self.session_file))
        # The safety core's placement, no Pinocchio (run interpreted: registry.Kind.compiled).
        self.arm = ArmGeometry(load_robot_config(ctx.resolve(s.robot)))
        cam = s.camera
        self.cam = cam
        self.renderer: OverlayRenderer | None = None
        self.detector: RealPartDetector | None = None
        if cam is not None:
            rgb_T_depth = cam.rgb_from_depth().matrix()
            rgb_T_base = rgb_T_depth @ invert_transform(cam.base_T_depth())
            self.renderer = OverlayRenderer(cam.rgb, rgb_T_base, cam.depth, rgb_T_depth)
        self.parts_cam = s.parts_camera or cam
        if self.parts_cam is not None:
            table = next((f for f in s.session.fixed if f.name == s.table), None)
            if table is not None:
                pc = self.parts_cam
                self.detector = RealPartDetector(pc.depth, pc.base_T_depth(), table)
        self.tick_period_s = 0.1
        self._keys: dict[str, type[Message]] = {
            bus.key("human/gestures"): GestureEvent,
            bus.key(s.skeletons_stream): Skeletons,
            bus.key(s.joint_state_stream): JointState,
            bus.key("safety/speed_override"): SpeedOverride,
            bus.key("ar/command"): ArCommand,
        }
        # Camera frames arrive raw and are decoded only when used (a few per second):
        # decoding every 1 MB frame would cost more than drawing.
        self._raw_keys: list[str] = []
        self._overlay_rgb_key = bus.key(f"camera/{cam.name}/rgb") if cam else ""
        self._overlay_depth_key = bus.key(f"camera/{cam.name}/depth") if cam else ""
        self._parts_depth_key = ""
        if self.parts_cam is not None:
            self._parts_depth_key = bus.key(f"camera/{self.parts_cam.name}/depth")
        self._raw_keys = sorted(
            {
                k
                for k in (self._overlay_rgb_key, self._overlay_depth_key, self._parts_depth_key)
                if k
            }
        )
        # The frames the renderer and the detector were built for, per key (width,
        # height, encoding): their arithmetic is with the camera's own rays, so a frame
        # of another size (0 pixels wide decodes) is refused, not drawn.
        self._frames: dict[str, tuple[int, int, str]] = {}
        if cam is not None:
            self._frames[self._overlay_rgb_key] = (cam.rgb.width, cam.rgb.height, "rgb8")
            self._frames[self._overlay_depth_key] = (cam.depth.width, cam.depth.height, "16UC1")
        if self.parts_cam is not None:
            pd = self.parts_cam.depth
            self._frames[self._parts_depth_key] = (pd.width, pd.height, "16UC1")
        self._raw_depth: RawSample | None = None
        self._next_decode_ns: dict[str, int] = {}
        self.undecodable = 0
        self._parts_key, self._events_key = bus.key("ar/parts"), bus.key("ar/events")
        self._real_key = bus.key("ar/real_parts")
        self._overlay_key = bus.key(f"camera/{cam.name}/overlay_jpeg") if cam else ""
        self._people: dict[int, dict[str, np.ndarray]] = {}
        self._override: SpeedOverride | None = None
        self._robot: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        # The joints over the last seconds: a table frame's robot is where the arm was at
        # its exposure, not where it is when the frame is handled (a moving arm's links,
        # left out where they are now, were found as parts where they were). The newest
        # angles' capsules are placed when something uses them (an overlay, a
        # placement), not at each of the 125 joint states a second.
        self._joints = JointHistory(s.real_parts_joint_gap_s)
        self._robot_q: np.ndarray | None = None
        self.real_parts_without_joints = 0
        self._depth: RawImage | None = None
        self._depth_sample: RawSample | None = None
        self._last_overlay_ns = 0
        self._last_real_ns = 0
        self._last_parts_ns = 0
        self.mjpeg = MjpegServer(s.mjpeg_port) if s.mjpeg_port else None
        self.overlays = 0

    def inputs(self) -> dict[str, type[Message]]:
        return dict(self._keys)

    def counts(self) -> dict[str, int]:
        return {"real_parts_without_joints": self.real_parts_without_joints}

    def raw_inputs(self) -> tuple[str, ...]:
        return tuple(self._raw_keys)

    def on_raw(self, sample: RawSample) -> Outputs:
        key, now = sample.key, sample.received_ns
        out: list[tuple[str, Message]] = []
        if key == self._overlay_depth_key:
            self._raw_depth = sample  # decoded when an overlay needs it
        periods = {
            self._parts_depth_key: self.settings.real_parts_period_s,
            self._overlay_rgb_key: 1.0 / self.settings.overlay_rate_hz,
        }
        period = periods.get(key)
        if period is None or now < self._next_decode_ns.get(key, 0):
            return ()
        # The next one is due a period after this one was (so the rate is at most the
        # configured one), but no sooner than half a period from now: frames that come
        # at the configured rate with jitter are all taken, not every other one (a gate
        # of a period from this arrival would drop each that comes a little early).
        period_ns = int(period * 1e9)
        due = self._next_decode_ns.get(key, now - period_ns // 2)
        self._next_decode_ns[key] = max(due + period_ns, now + period_ns // 2)
        msg = self._decode(sample)
        if msg is None:
            return ()
        if key == self._parts_depth_key:
            out += self._real_parts(msg, force=True)
        if key == self._overlay_rgb_key:
            out += self._overlay(msg, force=True)
        return out

    def _overlay_depth(self) -> RawImage | None:
        """The newest depth frame of the overlay's camera, decoded once."""
        raw = self._raw_depth
        if raw is not None and raw is not self._depth_sample:
            self._depth_sample = raw
            depth = self._decode(raw)
            if depth is not None:
                self._depth = depth
        return self._depth

    def _decode(self, sample: RawSample) -> RawImage | None:
        try:
            schema = schema_of_encoding(sample.encoding)
            if schema and schema != RawImage.SCHEMA:  # as the typed inputs check it
                raise ValueError(f"schema {schema!r}, expected {RawImage.SCHEMA!r}")
            msg = self.bus.codec.decode(sample.payload, RawImage, sample.encoding)
            frame = self._frames.get(sample.key)
            if frame is None:  # zenoh delivers on the subscribed keys only
                raise ValueError(f"no camera frame is expected on {sample.key[:200]!r}")
            w, h, want = frame
            if (msg.width, msg.height, msg.encoding) != (w, h, want):
                raise ValueError(
                    f"image {msg.width}x{msg.height} {msg.encoding}, expected {w}x{h} {want}"
                )
            return msg
        except (ValueError, TypeError) as exc:
            self.undecodable += 1
            # Counted in the heartbeat, logged rate-limited, like a typed input's.
            self.bus.rejects.reject(sample.key, f"{RawImage.SCHEMA}: {exc}")
            return None

    # --- inputs -----------------------------------------------------------------------
    def on_message(self, key: str, msg: Message) -> Outputs:
        if isinstance(msg, GestureEvent):
            return self._gesture(msg)
        if isinstance(msg, Skeletons):
            for person in msg.people:
                joints = {str(j.name): np.asarray(j.position_m) for j in person.joints}
                self._people[person.track_id] = joints
                for hand in ("left", "right"):
                    if f"hand_{hand}" in joints:
                        self.session.hand_seen(
                            msg.stamp_ns,
                            person.track_id,
                            hand,
                            joints[f"hand_{hand}"],
                            joints.get(f"elbow_{hand}"),
                        )
            return self._changed(msg.stamp_ns, self.session.expire(msg.stamp_ns), force=False)
        if isinstance(msg, JointState):
            q = np.asarray(msg.position_rad, dtype=float)
            problem = self.arm.robot.joints_problem(q)
            if problem is not None:  # not the arm: its links there would be anywhere
                self.bus.rejects.reject(key, f"{JointState.SCHEMA}: {problem}")
                return ()
            self._joints.add(msg.stamp_ns, q)
            return ()
        if isinstance(msg, SpeedOverride):
            self._override = msg
            return ()
        if isinstance(msg, ArCommand):
            return self._command(msg)
        assert isinstance(msg, RawImage)
        out: list[tuple[str, Message]] = []
        if key == self._parts_depth_key:
            out += self._real_parts(msg)
        if key == self._overlay_depth_key:
            self._depth = msg
        elif not key.endswith("/depth"):
            out += self._overlay(msg)
        return out

    def _gesture(self, g: GestureEvent) -> Outputs:
        if g.frame_id != "base":
            return [
                (
                    self._events_key,
                    self._rejected(g.stamp_ns, f"gesture in frame {g.frame_id!r}, expected 'base'"),
                )
            ]
        joints = self._people.get(g.track_id, {})
        self._place_robot()
        if g.gesture == "take":
            events = self.session.take(
                g.stamp_ns,
                g.track_id,
                g.hand,
                np.asarray(g.position_m),
                joints.get(f"elbow_{g.hand}"),
            )
        else:
            events = self.session.place(g.stamp_ns, g.track_id, g.hand)
        return self._changed(g.stamp_ns, events, force=bool(events))

    def _command(self, c: ArCommand) -> Outputs:
        if c.action == "list":
            return [(self._parts_key, self._parts_msg(c.stamp_ns))]
        if c.action == "reset":
            return self._changed(c.stamp_ns, self.session.reset(c.stamp_ns), force=True)
        events = self.session.remove(c.stamp_ns, c.part_id)
        if not events:
            return [
                (self._events_key, self._rejected(c.stamp_ns, f"no part {c.part_id} to remove"))
            ]
        return self._changed(c.stamp_ns, events, force=True)

    def _place_robot(self) -> None:
        """The robot's capsules at the newest joint angles, for the session and drawing."""
        newest = self._joints.newest()
        if newest is None or newest[1] is self._robot_q:
            return
        q = newest[1]
        caps = self.arm.place(q)
        self._robot = (caps.p0, caps.p1, caps.radius)
        self.session.set_robot(caps.p0, caps.p1, caps.radius, self.arm.names)
        self._robot_q = q

    def _rejected(self, stamp_ns: int, reason: str) -> ArEvent:
        return ArEvent(
            stamp_ns=stamp_ns, frame_id="base", kind="rejected", part_id=0, reason=reason
        )

    def _changed(self, stamp_ns: int, events: list[PartEvent], force: bool) -> Outputs:
        out: list[tuple[str, Message]] = [(self._events_key, _event_msg(e)) for e in events]
        if events and self.session_file is not None:
            tmp = self.session_file.with_suffix(".tmp")
            tmp.write_text(self.session.to_json())
            tmp.replace(self.session_file)  # never a half-written session
        if force or events or stamp_ns - self._last_parts_ns > 1_000_000_000:
            out.append((self._parts_key, self._parts_msg(stamp_ns)))
            self._last_parts_ns = stamp_ns
        return out

    def _parts_msg(self, stamp_ns: int) -> ArParts:
        parts = []
        for p in sorted(self.session.parts.values(), key=lambda p: p.part_id):
            pos = p.base_T_part[:3, 3]
            parts.append(
                ArPart(
                    part_id=p.part_id,
                    part=p.spec.name,
                    state=p.state,
                    position_m=(float(pos[0]), float(pos[1]), float(pos[2])),
                    quaternion_xyzw=matrix_to_quaternion_xyzw(p.base_T_part[:3, :3]),
                    size_m=p.spec.size_m,
                    colour_rgb=p.spec.colour_rgb,
                    track_id=None if p.holder is None else p.holder[0],
                    hand=None if p.holder is None else p.holder[1],  # type: ignore[arg-type]
                )
            )
        return ArParts(stamp_ns=stamp_ns, frame_id="base", parts=tuple(parts))

    # --- camera -----------------------------------------------------------------------
    def _real_parts(self, depth_msg: RawImage, force: bool = False) -> Outputs:
        every = int(self.settings.real_parts_period_s * 1e9)
        if self.detector is None:
            return ()
        if not force and depth_msg.stamp_ns - self._last_real_ns < every:
            return ()
        self._last_real_ns = depth_msg.stamp_ns
        robot: tuple[np.ndarray | None, ...] = (None, None, None)  # a cell with no arm
        if self._joints.newest() is not None:
            q = self._joints.at(depth_msg.stamp_ns)
            if q is None:
                # No joints near the frame: where the arm was is unknown, and a link
                # left in would be a part the program goes for. No detection this time.
                self.real_parts_without_joints += 1
                return ()
            caps = self.arm.place(q)
            # the tool's markers too: the capsules (the safety geometry) leave them out
            centres, radii = self.arm.target_spheres(caps)
            robot = (
                np.vstack([caps.p0, centres]),
                np.vstack([caps.p1, centres]),
                np.concatenate([caps.radius, radii]),
            )
        found = self.detector.detect(depth_m(depth_msg), *robot)
        assert self.parts_cam is not None
        msg = RealParts(
            stamp_ns=depth_msg.stamp_ns,
            frame_id="base",
            camera=self.parts_cam.name,
            parts=tuple(
                RealPartPose(
                    position_m=tuple(float(v) for v in p.position_m),  # type: ignore[arg-type]
                    yaw_rad=p.yaw_rad,
                    size_m=tuple(float(v) for v in p.size_m),  # type: ignore[arg-type]
                    points=p.points,
                )
                for p in found
            ),
        )
        return [(self._real_key, msg)]

    def _overlay(self, rgb_msg: RawImage, force: bool = False) -> Outputs:
        every = int(1e9 / self.settings.overlay_rate_hz)
        if self.renderer is None:
            return ()
        if not force and rgb_msg.stamp_ns - self._last_overlay_ns < every:
            return ()
        self._last_overlay_ns = rgb_msg.stamp_ns
        image = self.draw(rgb_msg)
        ok, jpeg = cv2.imencode(
            ".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 80]
        )
        if not ok:
            return ()
        data = jpeg.tobytes()
        if self.mjpeg is not None:
            self.mjpeg.push(data)
        self.overlays += 1
        msg = CompressedImage(
            stamp_ns=rgb_msg.stamp_ns,
            timestamp=FoxgloveTime.from_ns(rgb_msg.stamp_ns),
            frame_id=rgb_msg.frame_id,
            format="jpeg",
            data=data,
        )
        return [(self._overlay_key, msg)]

    def draw(self, rgb_msg: RawImage) -> np.ndarray:
        """The overlay on one colour frame (also used for the demo's snapshots)."""
        assert self.renderer is not None
        r = self.renderer
        image = rgb_pixels(rgb_msg).copy()
        self._place_robot()
        parts = [
            DrawnPart(
                p.box(),
                p.spec.colour_rgb,
                refused=bool(p.state == "held" and self.session.collision(p)),
            )
            for p in self.session.parts.values()
        ]
        measured = None
        # The measured depth only hides parts: without one to draw it is not needed.
        depth = self._overlay_depth() if parts else None
        if depth is not None and abs(depth.stamp_ns - rgb_msg.stamp_ns) < 50_000_000:
            measured = r.depth_in_rgb(depth_m(depth))
        r.draw_parts(image, parts, measured)
        r.draw_skeletons(image, list(self._people.values()), (80, 200, 255))
        ov = self._override
        if self._robot is not None and ov is not None:
            sp = ov.protective_distance_m or 0.0
            r.draw_envelope(image, *self._robot, sp, ov.scale)
        if ov is not None:
            text = f"override {ov.scale:.2f}" + (" STOP" if ov.stop else "")
            if ov.separation_m is not None:
                text += f"  separation {ov.separation_m:.2f} m"
            r.draw_status(image, text, ov.stop)
        return image

    def on_tick(self, now_ns: int) -> Outputs:
        return ()

    def status(self) -> tuple[str, str]:
        placed = len(self.session.placed())
        held = len(self.session.parts) - placed
        return "ok", f"{placed} placed, {held} held, {self.overlays} overlays"

    def close(self) -> None:
        if self.mjpeg is not None:
            self.mjpeg.close()
