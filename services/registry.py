"""Which service kinds exist, where their config type and node live.

Modules are named as strings and imported only when needed, so loading a cell
config does not import every service's dependencies.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

__all__ = ["KINDS", "Kind", "config_type_for", "kind", "known_kinds", "node_class_for"]


@dataclass(frozen=True)
class Kind:
    """A service implementation.

    Attributes:
        name: The kind's name (``kind = ...`` in a service table).
        config: ``module:Type`` of its settings struct.
        node: ``module:Class`` of its node.
        description: One line for ``hricell run --help``.
        router: The process's session is the host's zenoh router.
        compiled: False: its process runs its kernels as plain Python (the launcher
            starts it with ``--interpreted-kernels``, which calls
            :func:`kinematics.jit.interpret_kernels` before anything is imported), so
            it never imports numba and maps no LLVM. For kinds that call
            a kernel a few times a second at most, where interpreted it takes under a
            millisecond (the event handler's IK, the AR overlay's arm placement).
    """

    name: str
    config: str
    node: str
    description: str
    router: bool = False
    compiled: bool = True


KINDS: dict[str, Kind] = {
    k.name: k
    for k in (
        Kind(
            "router",
            "services.router.node:RouterSettings",
            "services.router.node:RouterNode",
            "the host's zenoh router (started first by the launcher)",
            router=True,
        ),
        Kind(
            "health_monitor",
            "services.health_monitor.core:HealthMonitorSettings",
            "services.health_monitor.node:HealthMonitorNode",
            "aggregates heartbeats into monitor/health",
        ),
        Kind(
            "recorder",
            "services.recorder.core:RecorderSettings",
            "services.recorder.node:RecorderNode",
            "records bus traffic to MCAP",
        ),
        Kind(
            "replay",
            "services.replay.core:ReplaySettings",
            "services.replay.node:ReplayNode",
            "republishes an MCAP recording with its original timing",
        ),
        Kind(
            "camera",
            "services.camera.core:CameraSettings",
            "services.camera.node:CameraNode",
            "a camera: RealSense, Kinect v1 (freenect) or a recording",
        ),
        Kind(
            "sim",
            "sim.scene:SimSettings",
            "services.sim.node:SimNode",
            "the cell simulator: cameras, robot controller, people, ground truth",
        ),
        Kind(
            "calibration",
            "services.calibration.node:CalibrationSettings",
            "services.calibration.node:CalibrationNode",
            "collects camera and joint-state streams and writes a calibration file",
        ),
        Kind(
            "arm_tracker",
            "services.arm_tracker.node:ArmTrackerServiceSettings",
            "services.arm_tracker.node:ArmTrackerNode",
            "tracks the arm from its camera markers, fused with the encoders",
        ),
        Kind(
            "safety_supervisor",
            "services.safety_supervisor.core:SupervisorSettings",
            "services.safety_supervisor.node:SupervisorNode",
            "speed and separation monitoring: publishes safety/speed_override",
        ),
        Kind(
            "event_handler",
            "services.event_handler.settings:EventHandlerSettings",
            "services.event_handler.node:EventHandlerNode",
            "validates and prioritises commands from applications for the robot",
            compiled=False,
        ),
        Kind(
            "robot",
            "services.robot.core:RobotSettings",
            "services.robot.node:RobotNode",
            "the software robot: executes commands on a driver under the speed override",
        ),
        Kind(
            "ar_overlay",
            "services.ar_overlay.settings:ArOverlaySettings",
            "services.ar_overlay.node:ArOverlayNode",
            "virtual parts by gesture, the AR overlay image, real parts on the table",
            compiled=False,
        ),
        Kind(
            "assembly",
            "services.assembly.core:AssemblySettings",
            "services.assembly.node:AssemblyNode",
            "the assembly program: real parts into the fixture via the event handler",
        ),
        Kind(
            "viewer",
            "services.viewer.core:ViewerSettings",
            "services.viewer.node:ViewerNode",
            "the 3D cell viewer (meshcat, in a browser on loopback)",
        ),
        Kind(
            "skeleton_player",
            "services.skeleton_player.core:SkeletonPlayerSettings",
            "services.skeleton_player.node:SkeletonPlayerNode",
            "publishes a recorded Kinect skeleton stream as human/skeletons",
        ),
        Kind(
            "skeleton",
            "services.skeleton.node:SkeletonServiceSettings",
            "services.skeleton.node:SkeletonNode",
            "tracks people's skeletons from depth; publishes human/skeletons and human/gestures",
        ),
    )
}


def known_kinds() -> tuple[str, ...]:
    """Names of every service kind, sorted."""
    return tuple(sorted(KINDS))


def kind(name: str) -> Kind:
    """The :class:`Kind` called ``name`` (``KeyError`` if unknown)."""
    return KINDS[name]


def _load(ref: str) -> Any:
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


def config_type_for(name: str) -> type[Any]:
    """The settings struct of kind ``name``."""
    t: type[Any] = _load(KINDS[name].config)
    return t


def node_class_for(name: str) -> type[Any]:
    """The node class of kind ``name``."""
    t: type[Any] = _load(KINDS[name].node)
    return t
