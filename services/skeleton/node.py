"""Skeleton tracker node: a depth camera and the joint state in, ``human/skeletons`` and
``human/gestures`` out.

Inputs: ``camera/<name>/depth`` (16UC1 mm) and ``camera/<name>/camera_info`` of the
configured camera, and ``robot/joint_state`` (the arm's capsules are taken out of
the foreground). The camera's pose comes from its calibration in the config (the
same camera table as the simulator's). A ``camera_info`` whose size or focal length
disagrees with the configured intrinsics is rejected and counted; so are frames of
the wrong size or encoding, and frames the :class:`FrameGuard` refuses (stamps that go
back or repeat, a frozen image): nothing is published for them, so the skeletons go
stale and the supervisor stops the robot. Rejections are counted in the heartbeat.
"""

from __future__ import annotations

import time
from functools import partial
from typing import Annotated, Any

import msgspec
import numpy as np

from bus import BaseBus
from bus.messages import (
    CameraInfo,
    JointState,
    Message,
    Person,
    RawImage,
    SkeletonJoint,
    Skeletons,
)
from kinematics import load_robot_config
from kinematics.arm_geometry import ArmGeometry
from perception.skeleton.core import OUTPUT_JOINTS, SkeletonCore, SkeletonFrame, TrackerSettings
from perception.skeleton.gestures import GestureEventData
from perception.skeleton.skeleton_gestures import gesture_message
from sensors.camera import CameraMount
from sensors.camera_frames import depth_mm
from services.runtime.frame_guard import FrameGuard, FrameGuardSettings
from services.runtime.idle_worker import IdleWorker
from services.runtime.node import Node, Outputs, ServiceContext

__all__ = ["SkeletonNode", "SkeletonServiceSettings", "skeletons_message"]

#: Metres per unit of a 16UC1 depth image.
MM = 1e-3


class SkeletonServiceSettings(
    msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True
):
    """``[services.<name>]`` of kind ``skeleton``.

    Attributes:
        camera: The depth camera as calibrated (name, pose or look_from/look_at, intrinsics).
        robot: Robot description file (its capsules are removed), "" for none.
        tracker: Tracker settings (background, people, body, filter, gestures).
        camera_timeout_s: A camera silent this long makes the service degraded.
        frame_guard: Checks of the depth stream (frozen images, stamps).
        hypotheses_nice: Added to the nice value of the thread that tries each frame's
            other hypotheses once its skeletons are out (0: the service's priority).
            Higher lets the other cameras' trackers and the safety supervisor, still
            on the same frame instant, have the cores first.
        hypotheses_sched_idle: Run that thread under ``SCHED_IDLE`` too (Linux): only
            on a core no other thread wants, given up at once to one that wakes. Off
            by default: the thread holds the interpreter's lock while it runs, and
            on a machine whose cores are busy (another program at normal priority)
            it is not scheduled for seconds while holding it: the tracker's own
            thread waits as long, and no skeletons come (priority inversion).
        hypotheses_wait_s: When the next frame comes, how long it waits at most for the
            last frame's hypotheses to end; they are dropped past it (a busy machine
            starves that thread), and the frame starts from its tracked fit.
    """

    camera: CameraMount
    robot: str = "robots/lrmate200ib_opw.toml"
    tracker: TrackerSettings = TrackerSettings()
    camera_timeout_s: float = 1.0
    frame_guard: FrameGuardSettings = FrameGuardSettings()
    hypotheses_nice: Annotated[int, msgspec.Meta(ge=0, le=19)] = 10
    hypotheses_sched_idle: bool = False
    hypotheses_wait_s: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.02


def skeletons_message(frame: SkeletonFrame, source: str) -> Skeletons:
    """The ``human/skeletons`` message of one tracked frame (base frame)."""
    people = []
    for p in frame.people:
        # Whole arrays to lists at once: per-joint numpy calls cost more than the message.
        pos, vel = p.positions_m.tolist(), p.velocities_m_s.tolist()
        cov = p.covariances_m2.reshape(len(OUTPUT_JOINTS), 9).tolist()
        conf = np.clip(p.confidence, 0.0, 1.0).tolist()
        joints = tuple(
            SkeletonJoint(
                name=name,  # type: ignore[arg-type]
                position_m=tuple(pos[i]),  # type: ignore[arg-type]
                velocity_m_s=tuple(vel[i]),  # type: ignore[arg-type]
                confidence=conf[i],
                covariance_m2=tuple(cov[i]),
            )
            for i, name in enumerate(OUTPUT_JOINTS)
        )
        people.append(Person(track_id=p.track_id, joints=joints))
    return Skeletons(stamp_ns=frame.stamp_ns, frame_id="base", people=tuple(people), source=source)


class SkeletonNode(Node):
    """Runs :class:`SkeletonCore` on the bus."""

    kernel_modules = ("perception.skeleton.", "kinematics.")

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        super().__init__(ctx, bus)
        self.settings: SkeletonServiceSettings = ctx.settings
        cam = self.settings.camera
        arm = (
            ArmGeometry(load_robot_config(ctx.resolve(self.settings.robot)))
            if self.settings.robot
            else None
        )
        self.core = SkeletonCore(cam.depth, cam.base_T_depth(), self.settings.tracker, arm)
        self._depth_key = bus.key(f"camera/{cam.name}/depth")
        self._info_key = bus.key(f"camera/{cam.name}/camera_info")
        self._joint_key = bus.key("robot/joint_state")
        self._skeletons = bus.key("human/skeletons")
        self._gestures = bus.key("human/gestures")
        self._last_frame_ns: int | None = None
        self.guard = FrameGuard(1.0 / cam.fps, self.settings.frame_guard)
        self._last_guard_ns: int | None = None
        self.published = 0
        self.events = 0
        #: Depth frames of the wrong size or encoding.
        self.frames_refused = 0
        #: Frames whose hypotheses were tried on the node's thread: the idle thread
        #: was still held by a starved batch.
        self.hypotheses_inline = 0
        #: The thread that tries each frame's other hypotheses after its skeletons are out.
        self.hypotheses: IdleWorker[list[Any]] = IdleWorker(
            f"{ctx.instance}-hypotheses",
            self.settings.hypotheses_nice,
            self.settings.hypotheses_sched_idle,
        )

    def inputs(self) -> dict[str, type[Message]]:
        return {
            self._depth_key: RawImage,
            self._info_key: CameraInfo,
            self._joint_key: JointState,
        }

    def queue_depths(self) -> dict[str, int]:
        # Only the newest depth frame: a busy tracker skips the stale ones (counted as
        # dropped in the heartbeat) instead of queueing them and adding latency.
        return {self._depth_key: 1}

    def _reject(self, key: str, problem: str) -> None:
        self.bus.rejects.reject(key, problem)  # counted in the heartbeat, logged rate-limited

    def on_message(self, key: str, msg: Message) -> Outputs:
        k = self.settings.camera.depth
        if isinstance(msg, JointState):
            try:
                self.core.joint_state(msg.stamp_ns, np.asarray(msg.position_rad))
            except ValueError as exc:
                self._reject(key, str(exc))
            return ()
        if isinstance(msg, CameraInfo):
            if (msg.width, msg.height) != (k.width, k.height) or abs(msg.K[0] - k.fx) > 1.0:
                self._reject(
                    key,
                    f"camera_info {msg.width}x{msg.height} fx {msg.K[0]:.1f} "
                    f"disagrees with the calibration ({k.width}x{k.height} fx {k.fx:.1f})",
                )
            return ()
        assert isinstance(msg, RawImage)
        if (msg.width, msg.height, msg.encoding) != (k.width, k.height, "16UC1"):
            self._reject(
                key,
                f"image {msg.width}x{msg.height} {msg.encoding}, expected "
                f"{k.width}x{k.height} 16UC1",
            )
            self.frames_refused += 1
            return ()
        self._last_frame_ns = time.monotonic_ns()
        verdict = self.guard.check(msg.stamp_ns, msg.data)
        if not verdict.ok:
            self._last_guard_ns = self._last_frame_ns
            self._reject(key, f"frame stamped {msg.stamp_ns}: {verdict.problem}")
            return ()
        self._collect_hypotheses()  # the last frame's: they seed this one
        # The gestures and the background update wait until the skeletons are out.
        frame = self.core.step(msg.stamp_ns, depth_mm(msg), MM, defer_finish=True)
        out: list[tuple[str, Message]] = []
        if self.core.background.ready:
            out.append((self._skeletons, skeletons_message(frame, self.ctx.instance)))
            self.published += 1
        out += self._gesture_outputs(frame.events)  # an unfinished earlier frame's, if any
        return out

    def _gesture_outputs(self, events: list[GestureEventData]) -> list[tuple[str, Message]]:
        self.events += len(events)
        return [(self._gestures, gesture_message(e, "base")) for e in events]

    def after_outputs(self) -> Outputs:
        # The skeletons are out: the frame's gestures and background update, then its
        # other hypotheses (they seed the next frame) on the low-priority thread, so
        # they add nothing to this frame's latency nor to the other services' on the
        # same instant. The hypotheses start after the rest: the two share the core.
        out = self._gesture_outputs(self.core.finish()) if self.core.unfinished else []
        if self.core.pending_hypotheses:
            batch = self.core.take_hypotheses()
            if not self.hypotheses.submit(partial(self.core.try_hypotheses, batch)):
                # A starved batch still holds the thread (the machine is busy): try
                # these here, at the node's priority, as the loop did before the
                # thread. The next frame waits for them, not this one's skeletons;
                # without them a busy machine's arms are not re-seeded, and tracking
                # (and the gestures) degrade.
                self.core.apply_hypotheses(self.core.try_hypotheses(batch))
                self.hypotheses_inline += 1
        return out

    def _collect_hypotheses(self) -> None:
        done, outcomes = self.hypotheses.collect(self.settings.hypotheses_wait_s)
        if done and outcomes:
            self.core.apply_hypotheses(outcomes)

    def close(self) -> None:
        if not self.hypotheses.close():
            self.log.warning("the hypotheses thread was still running at stop (starved)")

    def status(self) -> tuple[str, str]:
        now = time.monotonic_ns()
        t = self._last_frame_ns
        cam = self.settings.camera.name
        if self.core.frames == 0:
            refused = self.frames_refused + sum(self.guard.rejected.values())
            if refused:
                return "degraded", f"{cam}: {refused} frames refused, none tracked yet"
            return "starting", f"waiting for the first depth frame from {cam}"
        if t is None or now - t > self.settings.camera_timeout_s * 1e9:
            return "degraded", f"no depth frames from {cam}"
        if not self.core.background.ready:
            return "starting", "learning the background"
        g = self.guard
        if self._last_guard_ns is not None and now - self._last_guard_ns < 1e9:
            return "degraded", f"{cam}: frames refused {g.rejected}"
        dropped = f", {g.dropped} dropped" if g.dropped else ""
        late = ""
        if self.hypotheses.abandoned or self.hypotheses_inline:
            late = (
                f", machine busy: hypotheses of {self.hypotheses.abandoned} frames dropped, "
                f"{self.hypotheses_inline} tried inline"
            )
        return "ok", f"{self.published} frames, {self.events} gestures{dropped}{late}"
