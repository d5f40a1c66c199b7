"""The simulated cell's description (``[services.sim]`` settings) and its solids."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.configfile import StrictConfig
from kinematics.robot_config import Placement
from sensors.camera import CameraMount
from sim.arm_gestures import ScriptedGesture
from sim.controller import ControllerSettings, RobotEffects
from sim.depth_effects import IDEAL_DEPTH, REALISTIC_DEPTH, DepthEffects
from sim.raycast import BOX, CAPSULE, SPHERE, pack

__all__ = [
    "MATERIALS",
    "BoxSpec",
    "CameraSpec",
    "CameraTiming",
    "Material",
    "PersonSpec",
    "SimSettings",
    "static_solids",
]

Array = NDArray[np.float64]

#: Materials: id -> (name, rgb colour). Dark ones absorb the Kinect's IR.
MATERIALS: dict[int, tuple[str, tuple[int, int, int]]] = {
    0: ("floor", (120, 120, 120)),
    1: ("wall", (200, 200, 190)),
    2: ("table", (150, 110, 70)),
    3: ("robot", (240, 200, 0)),
    4: ("person", (60, 90, 160)),
    5: ("part", (40, 160, 60)),
    6: ("marker_red", (230, 30, 30)),
    7: ("marker_green", (30, 220, 30)),
    8: ("marker_blue", (30, 30, 230)),
    9: ("dark", (25, 25, 25)),
    10: ("skin", (220, 180, 150)),
    11: ("plate", (235, 235, 235)),
}
Material = int


class BoxSpec(StrictConfig, frozen=True, kw_only=True):
    """A box: centre, size (full lengths), yaw, material."""

    name: str
    center_m: tuple[float, float, float]
    size_m: tuple[float, float, float]
    yaw_rad: float = 0.0
    material: Material = 2


class CameraTiming(StrictConfig, frozen=True, kw_only=True):
    """Timing effects of a camera stream (all 0 = ideal).

    Attributes:
        latency_s: Time from exposure to publication.
        jitter_s: Standard deviation of extra random publication delay.
        drop_prob: Probability a frame is lost.
        clock_offset_s: Camera clock minus controller clock.
        clock_drift_ppm: Camera clock runs fast by this many parts per million.
        frozen_s: Intervals ``(start_s, end_s)`` of cell time during which the camera
            repeats the last frame it sent before (the same pixels with new stamps: a
            driver stuck on one buffer).
        blackout_s: Intervals during which the camera sends nothing.
        stamp_back_s: Intervals during which the camera's stamps are ``stamp_back_by_s``
            earlier (its clock jumped back).
        stamp_back_by_s: How far the stamps go back in ``stamp_back_s``.
    """

    latency_s: Annotated[float, msgspec.Meta(ge=0.0)] = 0.0
    jitter_s: Annotated[float, msgspec.Meta(ge=0.0)] = 0.0
    drop_prob: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.0
    clock_offset_s: float = 0.0
    clock_drift_ppm: float = 0.0
    frozen_s: tuple[tuple[float, float], ...] = ()
    blackout_s: tuple[tuple[float, float], ...] = ()
    stamp_back_s: tuple[tuple[float, float], ...] = ()
    stamp_back_by_s: Annotated[float, msgspec.Meta(ge=0.0)] = 1.0

    def frozen_at(self, t_s: float) -> bool:
        """Whether the camera repeats its last frame at cell time ``t_s``."""
        return any(a <= t_s < b for a, b in self.frozen_s)

    def blackout_at(self, t_s: float) -> bool:
        """Whether the camera is silent at cell time ``t_s``."""
        return any(a <= t_s < b for a, b in self.blackout_s)

    def stamp_shift_ns(self, t_s: float) -> int:
        """What is added to the stamp at cell time ``t_s`` (negative when set back)."""
        back = any(a <= t_s < b for a, b in self.stamp_back_s)
        return -int(self.stamp_back_by_s * 1e9) if back else 0


class CameraSpec(CameraMount, frozen=True, kw_only=True):
    """One simulated RGB-D camera: a :class:`sensors.camera.CameraMount` and how the
    simulator draws and streams it.

    Attributes:
        phase_s: The first frame's time after the simulator's start: cameras in one
            cell are not synchronised, and two rendered at the same instant delay
            each other's frames by a whole render.
        effects: ``ideal`` or ``realistic``, or the effects spelled out.
        timing: Stream timing effects.
        render_rgb: Also render the colour image.
        rgb_every: Render the colour image every this many frames (1 = all; a camera
            whose colour only feeds a few-per-second overlay need not pay for all).
        points_period_s: Also publish the depth's decimated point cloud
            (``camera/<name>/points``, for the 3D scene) on the frame that starts each
            such period (0 = never).
        points_stride_px: Its decimation: one pixel in this many along each axis.
        occluded_s: Intervals ``(start_s, end_s)`` of cell time during which a hand
            covers the lens (0.3 m in front: too near for depth, so no data, and the
            RGB image sees only the hand).
        extrinsic_offset: A pose error the cell does not know about: the depth camera
            really sits at ``base_T_depth() @ extrinsic_offset`` (``depth_T_true``).
            The simulator renders from there; everything that reads the calibration
            keeps ``base_T_depth()``. None = no error.
    """

    phase_s: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.0
    effects: Literal["ideal", "realistic"] | DepthEffects = "ideal"
    timing: CameraTiming = CameraTiming()
    render_rgb: bool = True
    rgb_every: Annotated[int, msgspec.Meta(ge=1)] = 1
    points_period_s: Annotated[float, msgspec.Meta(ge=0.0)] = 1.0
    points_stride_px: Annotated[int, msgspec.Meta(ge=1, le=64)] = 16
    occluded_s: tuple[tuple[float, float], ...] = ()
    extrinsic_offset: Placement | None = None

    @classmethod
    def of(cls, mount: CameraMount) -> CameraSpec:
        """The simulated camera (ideal, 30 fps) at a real camera's mount."""
        return mount if isinstance(mount, CameraSpec) else cls(**msgspec.structs.asdict(mount))

    def occluded_at(self, t_s: float) -> bool:
        """Whether the lens is covered at cell time ``t_s``."""
        return any(a <= t_s < b for a, b in self.occluded_s)

    def rendered_base_T_depth(self) -> Array:
        """Where the simulator renders the depth camera from: ``base_T_depth()`` with
        the :attr:`extrinsic_offset` applied."""
        pose = self.base_T_depth()
        if self.extrinsic_offset is None:
            return pose
        out: Array = pose @ self.extrinsic_offset.matrix()
        return out

    def depth_effects(self) -> DepthEffects:
        """The effects as an object."""
        if isinstance(self.effects, DepthEffects):
            return self.effects
        return REALISTIC_DEPTH if self.effects == "realistic" else IDEAL_DEPTH


class PersonSpec(StrictConfig, frozen=True, kw_only=True):
    """A simulated person.

    Attributes:
        recording: Kinect skeleton file to borrow the body motion from ("" = standing).
        start_xy_m: Walk start (cell frame).
        end_xy_m: Walk turning point.
        speed_m_s: Walking speed.
        pause_s: Pause at the ends.
        start_s: When the walk starts.
        track_id: Id in the ground-truth skeleton stream.
    """

    recording: str = ""
    start_xy_m: tuple[float, float] = (4.0, 0.0)
    end_xy_m: tuple[float, float] = (0.5, 0.0)
    speed_m_s: Annotated[float, msgspec.Meta(gt=0.0)] = 1.0
    pause_s: Annotated[float, msgspec.Meta(ge=0.0)] = 3.0
    start_s: Annotated[float, msgspec.Meta(ge=0.0)] = 0.0
    track_id: Annotated[int, msgspec.Meta(ge=0)] = 1


def _default_cameras() -> tuple[CameraSpec, ...]:
    # Two Kinects on stands 1.8 m high behind the robot, left and right, looking over
    # it at the shared workspace and the approach from +x ([HRI-3D] uses two).
    return (
        CameraSpec(name="kinect_a", look_from_m=(-0.8, 1.0, 1.8), look_at_m=(1.5, 0.0, 0.6)),
        CameraSpec(name="kinect_b", look_from_m=(-0.8, -1.0, 1.8), look_at_m=(1.5, 0.0, 0.6)),
    )


class SimSettings(StrictConfig, frozen=True, kw_only=True):
    """``[services.sim]``: the whole simulated cell.

    Attributes:
        robot: Robot description file (relative to the cell config).
        seed: Random seed; the same seed repeats a run bit for bit.
        joint_state_rate_hz: Encoder publication rate.
        q_home_rad: Joint angles at start.
        controller: Controller behaviour.
        robot_effects: Servo and mechanical effects.
        cameras: The RGB-D cameras.
        people: The people.
        gestures: Scripted take/place arm gestures of the people.
        table: The work table.
        parts: Real parts on the table (picked by the cycle).
        fixture: Where the cycle places the parts.
        room_half_size_m: Half size of the square room around the robot.
        cycle: Run the pick-and-place cycle (with ``command_source = "cycle"``).
        command_source: Where the controller's moves come from: ``cycle`` (the
            built-in pick-and-place cycle, if ``cycle``) or ``bus`` (the software
            robot's ``robot/driver/command``; no cycle runs).
        override_stream: Where the controller's speed override comes from: the
            supervisor's ``safety/speed_override``, or ``robot/driver/override`` in a
            cell where the software robot applies it.
        tool_targets: What the tool carries for the cameras: the robot config's
            coloured ``colour_markers`` and/or its ``aruco_plate``.
        script_start: When the scenario's clock (people, scripted gestures, occlusions,
            camera faults) starts: ``at_start`` of the simulator, or ``cell_ready``, at
            the first ``monitor/health`` summary that finds every service healthy (the
            demo: a scenario that starts while the trackers are still loading would
            play its first visit to nobody). Until then it is held at its time 0.
    """

    robot: str = "robots/lrmate200ib_opw.toml"
    seed: int = 0
    joint_state_rate_hz: Annotated[float, msgspec.Meta(ge=10.0, le=1000.0)] = 125.0
    q_home_rad: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, -1.5707963267948966, 0.0)
    controller: ControllerSettings = ControllerSettings()
    robot_effects: RobotEffects = RobotEffects()
    cameras: tuple[CameraSpec, ...] = msgspec.field(default_factory=_default_cameras)
    people: tuple[PersonSpec, ...] = ()
    gestures: tuple[ScriptedGesture, ...] = ()
    table: BoxSpec = BoxSpec(name="table", center_m=(0.45, 0.0, 0.05), size_m=(0.5, 0.9, 0.1))
    parts: tuple[BoxSpec, ...] = (
        BoxSpec(name="part_1", center_m=(0.40, 0.25, 0.125), size_m=(0.05, 0.05, 0.05), material=5),
        BoxSpec(name="part_2", center_m=(0.50, 0.30, 0.125), size_m=(0.05, 0.05, 0.05), material=5),
    )
    fixture: BoxSpec = BoxSpec(
        name="fixture", center_m=(0.45, -0.25, 0.11), size_m=(0.12, 0.12, 0.02), material=9
    )
    room_half_size_m: Annotated[float, msgspec.Meta(gt=1.0)] = 5.0
    cycle: bool = True
    command_source: Literal["cycle", "bus"] = "cycle"
    override_stream: str = "safety/speed_override"
    tool_targets: tuple[Literal["colour_markers", "aruco_plate"], ...] = ("colour_markers",)
    script_start: Literal["at_start", "cell_ready"] = "at_start"


#: Object ids in the rendered buffers.
FLOOR_ID, WALLS_ID, TABLE_ID, FIXTURE_ID = 1, 2, 3, 4
#: A hand over a camera's lens (:attr:`CameraSpec.occluded_s`).
OCCLUDER_ID = 5
#: The ArUco plate on the tool.
PLATE_ID = 6
ARM_ID_BASE, PART_ID_BASE, MARKER_ID_BASE, PERSON_ID_BASE = 100, 200, 300, 1000


def box_solid(box: BoxSpec, object_id: int, center_m: Array | None = None) -> Array:
    """A :class:`BoxSpec` as a raycast solid, at ``center_m`` if given (a moved part)."""
    c, s = np.cos(box.yaw_rad), np.sin(box.yaw_rad)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return pack(
        BOX,
        object_id,
        box.material,
        np.asarray(box.center_m if center_m is None else center_m),
        np.asarray(box.size_m) / 2,
        rotation=rot,
    )


def static_solids(settings: SimSettings) -> Array:
    """Floor, walls, table and fixture: what never moves."""
    h = settings.room_half_size_m
    rows = [
        pack(BOX, FLOOR_ID, 0, np.array([0.0, 0.0, -0.05]), np.array([h, h, 0.05])),
        pack(BOX, WALLS_ID, 1, np.array([h + 0.05, 0.0, 1.5]), np.array([0.05, h, 1.5])),
        pack(BOX, WALLS_ID, 1, np.array([-h - 0.05, 0.0, 1.5]), np.array([0.05, h, 1.5])),
        pack(BOX, WALLS_ID, 1, np.array([0.0, h + 0.05, 1.5]), np.array([h, 0.05, 1.5])),
        pack(BOX, WALLS_ID, 1, np.array([0.0, -h - 0.05, 1.5]), np.array([h, 0.05, 1.5])),
        box_solid(settings.table, TABLE_ID),
        box_solid(settings.fixture, FIXTURE_ID),
    ]
    return np.stack(rows)


def capsule_solid(object_id: int, material: int, a: Array, b: Array, radius: float) -> Array:
    """A capsule solid."""
    return pack(CAPSULE, object_id, material, a, b, radius)


def sphere_solid(object_id: int, material: int, centre: Array, radius: float) -> Array:
    """A sphere solid."""
    return pack(SPHERE, object_id, material, centre, radius=radius)
