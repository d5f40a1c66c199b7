"""A throwaway out-of-tree plug-in for the tests: a robot driver whose controller is a
joint-space integrator of its own (with its own override watchdog), a camera source
and a service kind. The tests install it (a dist-info with entry points on
``sys.path``) to show a separate package plugs into hricell without touching it."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator

import msgspec
import numpy as np

from bus.messages import Message
from sensors.pinhole import Intrinsics
from services.camera.devices import DeviceError, Frame
from services.camera.sources import CameraSource, SourceContext
from services.registry import Kind
from services.robot.driver import DriverContext, DriverFeedback, DriverMove, RobotDriver
from services.runtime.node import Node


def _floats(v: np.ndarray) -> tuple[float, ...]:
    return tuple(float(x) for x in v)


class ToyDriver(RobotDriver):
    """A controller in the driver: moves in joint-space straight lines at the move's
    speed fraction times the override, the override's scale ramping at 4/s up and
    20/s down, stopping by itself when no override came for ``watchdog_s``."""

    name = "toy"
    synchronized_ptp = True

    def __init__(self, names: tuple[str, ...], q0: np.ndarray, vmax: np.ndarray, watchdog_s: float):
        self.names, self.vmax, self.watchdog_s = names, vmax, watchdog_s
        self.q = q0.astype(float).copy()
        self.qd = np.zeros_like(self.q)
        self.queue: deque[DriverMove] = deque()
        self.current: DriverMove | None = None
        self.scale = 0.0
        self.target = (0.0, True)
        self.fed_ns: int | None = None
        self.now_ns = 0
        self.done_id = ""
        self.paused = False
        self.stopped = True

    @classmethod
    def create(cls, ctx: DriverContext) -> ToyDriver:
        names = tuple(j.name for j in ctx.robot.joints)
        q0 = np.asarray(ctx.settings.get("q0_rad", [0.0] * len(names)), dtype=float)
        if q0.shape != (len(names),):
            raise ValueError(f"driver_settings.q0_rad: {len(q0)} values for {len(names)} joints")
        return cls(names, q0, ctx.robot.velocity_limits(), ctx.watchdog_s)

    def send_move(self, move: DriverMove) -> None:
        self.queue.append(move)

    def pause(self) -> None:
        self.paused = True

    def resume(self) -> None:
        self.paused = False

    def cancel(self) -> None:
        self.queue.clear()
        self.current = None

    def set_speed_override(self, scale: float, stop: bool, stamp_ns: int) -> None:
        self.target = (0.0 if stop else scale, stop)
        self.fed_ns = stamp_ns

    def protective_stop(self, stamp_ns: int) -> None:
        self.set_speed_override(0.0, True, stamp_ns)

    def poll(self, now_ns: int) -> None:
        dt = max(0.0, (now_ns - self.now_ns) / 1e9)
        self.now_ns = now_ns
        scale, stop = self.target
        if self.fed_ns is None or now_ns - self.fed_ns > self.watchdog_s * 1e9:
            scale, stop = 0.0, True  # the watchdog
        self.stopped = stop
        if self.paused:
            scale = 0.0
        step = scale - self.scale
        self.scale += min(max(step, -20.0 * dt), 4.0 * dt)
        if self.current is None and self.queue:
            self.current = self.queue.popleft()
        self.qd = np.zeros_like(self.q)
        if self.current is None:
            return
        goal = np.asarray(self.current.goal_rad, dtype=float)
        d = goal - self.q
        pace = float(np.max(np.abs(d) / self.vmax))
        if pace < 1e-9:
            self.done_id, self.current = self.current.move_id, None
            return
        speed = self.current.speed_fraction * self.scale  # of the limits, for the slowest joint
        t_left = pace / max(speed, 1e-12)
        frac = min(1.0, dt / t_left) if dt > 0 else 0.0
        self.qd = d / t_left if speed > 0 else self.qd
        self.q = self.q + frac * d
        if frac >= 1.0:
            self.done_id, self.current = self.current.move_id, None

    def feedback(self) -> DriverFeedback | None:
        return DriverFeedback(
            stamp_ns=self.now_ns,
            position_rad=_floats(self.q),
            velocity_rad_s=_floats(self.qd),
            speed_scale=self.scale,
            moving=bool(np.any(self.qd)),
            protective_stop=self.stopped,
            paused=self.paused,
            current_id=self.current.move_id if self.current else "",
            done_id=self.done_id,
            queued=len(self.queue),
        )

    def state_messages(self, now_ns: int) -> list[tuple[str, Message]]:
        fb = self.feedback()
        return [] if fb is None else fb.state_messages(self.names)


class EchoSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<name>]`` of the plug-in kind ``toy_echo``."""

    word: str = "hello"


class EchoNode(Node):
    """A node that does nothing but beat."""

    def inputs(self) -> dict[str, type[Message]]:
        return {}


KIND = Kind("toy_echo", "hricell_toy:EchoSettings", "hricell_toy:EchoNode", "a plug-in kind")


class ToyCamera(CameraSource):
    """A camera source of the plug-in: a flat wall at ``source_settings.depth_mm``,
    ``frames`` frames 33 ms apart, stamped from 1 s."""

    name = "toy_camera"

    def __init__(self, depth_mm: int, frames: int, width: int, height: int) -> None:
        self.depth_mm, self.n, self.width, self.height = depth_mm, frames, width, height
        self.closed = False

    @classmethod
    def open(cls, ctx: SourceContext) -> ToyCamera:
        depth = int(ctx.settings.get("depth_mm", 1500))
        if not 0 < depth < 65535:
            raise DeviceError(f"source_settings.depth_mm = {depth}: must be in (0, 65535) mm")
        return cls(depth, int(ctx.settings.get("frames", 3)), ctx.width, ctx.height)

    def frames(self) -> Iterator[Frame]:
        k = Intrinsics(width=self.width, height=self.height, fx=500.0, fy=500.0,
                       cx=self.width / 2, cy=self.height / 2)  # fmt: skip
        for i in range(self.n):
            depth = np.full((self.height, self.width), self.depth_mm, dtype=np.uint16)
            yield 1_000_000_000 + i * 33_000_000, depth, k, None, None
