"""Depth frames for the pipeline benchmark, rendered once by the simulator core.

Two Kinect v1-class cameras (realistic depth effects) watch 1, 2 or 4 people
walking to and fro on their own lanes in front of the robot, which stands at home.
Every walk has the same period, so the frames of one period play in a loop
without a jump. The frames are kept as messages; :meth:`FrameSet.payload` stamps
one and encodes it as a camera does (protobuf, about 0.03 ms for a 614 KB frame),
so publishing costs no rendering.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import msgspec

from bus import Codec
from bus.messages import RawImage
from bus.messages.base import FoxgloveTime
from sim.controller import ControllerSettings
from sim.engine import CellSim
from sim.run import run
from sim.scene import CameraSpec, PersonSpec, SimSettings

__all__ = ["CAMERAS", "FPS", "FrameSet", "render_frames", "walkers"]

FPS = 30.0
#: The front camera behind the robot (the demo's) and one at the side.
CAMERAS = (
    CameraSpec(
        name="cam0",
        look_from_m=(-0.8, 0.0, 1.6),
        look_at_m=(2.0, 0.0, 0.9),
        effects="realistic",
        render_rgb=False,
        fps=FPS,
    ),
    CameraSpec(
        name="cam1",
        look_from_m=(1.1, -2.7, 1.6),
        look_at_m=(2.0, 0.0, 0.9),
        effects="realistic",
        render_rgb=False,
        fps=FPS,
    ),
)


def walkers(n: int, loop_s: float) -> tuple[PersonSpec, ...]:
    """``n`` (1, 2 or 4) people on their own lanes 1.6-3 m in front of the robot,
    walking to and fro at 0.5 m/s; the whole scene repeats every ``loop_s``."""
    lanes = {1: (0.0,), 2: (-0.5, 0.5), 4: (-0.9, -0.3, 0.3, 0.9)}[n]
    pause_s = 0.4
    speed = 0.5
    length = speed * (loop_s / 2 - pause_s)
    out = []
    for i, y in enumerate(lanes):
        near = 1.6 + 0.3 * (i % 2)
        a, b = (near, y), (near + length, y)
        out.append(
            PersonSpec(
                start_xy_m=a if i % 2 == 0 else b,
                end_xy_m=b if i % 2 == 0 else a,
                speed_m_s=speed,
                pause_s=pause_s,
                track_id=i + 1,
            )
        )
    return tuple(out)


@dataclass
class FrameSet:
    """One loop of encoded depth frames per camera.

    Attributes:
        people: People in the scene.
        cameras: The cameras, as the simulator rendered them.
        joint_names: The robot's joints.
        q_home_rad: Where the robot stands.
        frames: Per camera name, the ``RawImage`` of every frame in order.
    """

    people: int
    cameras: tuple[CameraSpec, ...]
    joint_names: tuple[str, ...]
    q_home_rad: tuple[float, ...]
    frames: dict[str, list[RawImage]] = field(default_factory=dict)
    _codec: Codec = field(default_factory=Codec)

    def __len__(self) -> int:
        return min(len(v) for v in self.frames.values())

    @property
    def payload_bytes(self) -> int:
        """Size of one encoded frame."""
        return len(self._codec.encode(next(iter(self.frames.values()))[0]))

    def payload(self, camera: str, k: int, stamp_ns: int) -> bytes:
        """Frame ``k`` (modulo the loop) of ``camera``, stamped ``stamp_ns`` and encoded."""
        msg = self.frames[camera][k % len(self)]
        stamped = msgspec.structs.replace(
            msg, stamp_ns=stamp_ns, timestamp=FoxgloveTime.from_ns(stamp_ns)
        )
        return self._codec.encode(stamped)

    def image(self, camera: str, k: int, stamp_ns: int, codec: Codec) -> RawImage:
        """Frame ``k`` of ``camera`` decoded, as a tracker receives it."""
        return codec.decode(self.payload(camera, k, stamp_ns), RawImage)


def render_frames(
    people: int, loop_s: float, configs: Path, cameras: tuple[CameraSpec, ...] = CAMERAS
) -> FrameSet:
    """Render one loop (``loop_s``) of every camera with ``people`` walking."""
    settings = SimSettings(
        controller=ControllerSettings(require_override=False),
        cameras=cameras,
        people=walkers(people, loop_s),
        cycle=False,
    )
    sim = CellSim(settings, configs)
    out = FrameSet(
        people=people,
        cameras=cameras,
        joint_names=sim.joint_names,
        q_home_rad=tuple(settings.q_home_rad),
    )
    for cam in cameras:
        out.frames[cam.name] = []
    n = round(loop_s * FPS)
    for o in run(sim, loop_s) or []:
        msg = o.msg
        if not (isinstance(msg, RawImage) and o.stream.endswith("/depth")):
            continue
        name = o.stream.split("/")[1]
        if len(out.frames[name]) >= n:
            continue
        out.frames[name].append(msg)
    return out
