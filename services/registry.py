"""Which service kinds exist, where their config type and node live.

Modules are named as strings and imported only when needed, so loading a cell
config does not import every service's dependencies.

Kinds are found through the ``hricell.services`` entry points: each names a
:class:`Kind`, or a sequence of them. The built-in kinds register that way too
(``hricell = "services.registry:BUILTIN_KINDS"`` in pyproject.toml), so a separate
package adds a kind by declaring its own entry point. A source tree that is not
installed (no entry points at all) falls back to the built-ins.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Sequence
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from bus.errors import HricellError

__all__ = [
    "BUILTIN_KINDS",
    "ENTRY_POINT_GROUP",
    "KINDS",
    "Kind",
    "PluginError",
    "UnknownPluginError",
    "all_kinds",
    "config_type_for",
    "kind",
    "known_kinds",
    "load_plugin",
    "node_class_for",
    "plugin_names",
]

#: The entry-point group service kinds are registered under.
ENTRY_POINT_GROUP = "hricell.services"


class PluginError(HricellError):
    """A plug-in's entry point does not load or names something else.

    Attributes:
        group: The entry-point group.
        name: The entry point's name.
        problem: What is wrong.
    """

    def __init__(self, group: str, name: str, problem: str) -> None:
        self.group, self.name, self.problem = group, name, problem
        super().__init__(f"entry point {group}:{name}: {problem}")


class UnknownPluginError(ValueError):
    """A config names no registered plug-in of a group.

    Attributes:
        what: What is asked for (``driver``, ``source``).
        name: The name asked for.
        known: The registered names.
    """

    def __init__(self, what: str, name: str, known: tuple[str, ...]) -> None:
        self.what, self.name, self.known = what, name, known
        super().__init__(f"{what} = {name!r} is not a registered {what}; known: {', '.join(known)}")


def _plugin_entry_points(group: str, builtin: dict[str, str]) -> dict[str, EntryPoint]:
    found = {ep.name: ep for ep in entry_points(group=group)}
    if not found:  # a source tree that is not installed: the built-ins
        found = {n: EntryPoint(n, v, group) for n, v in builtin.items()}
    return found


def plugin_names(group: str, builtin: dict[str, str]) -> tuple[str, ...]:
    """The names registered under the entry-point ``group``, sorted (nothing is
    imported); ``builtin`` (name -> ``module:attr``) when none is (an uninstalled tree)."""
    return tuple(sorted(_plugin_entry_points(group, builtin)))


def load_plugin(group: str, builtin: dict[str, str], what: str, name: str, base: type) -> Any:
    """The subclass of ``base`` registered as ``name`` in ``group`` (imported now; typed
    ``Any`` since ``base`` is abstract: the caller names the type).

    Raises:
        UnknownPluginError: None is registered under that name.
        PluginError: Its entry point does not load or is not a ``base``.
    """
    eps = _plugin_entry_points(group, builtin)
    if name not in eps:
        raise UnknownPluginError(what, name, plugin_names(group, builtin))
    try:
        cls = eps[name].load()
    except Exception as exc:  # a broken plug-in must say which one it is
        raise PluginError(group, name, f"{eps[name].value} does not load: {exc}") from exc
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise PluginError(group, name, f"{eps[name].value} is {cls!r}, not a {base.__name__}")
    return cls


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


BUILTIN_KINDS: tuple[Kind, ...] = (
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
    Kind(
        "foxglove",
        "services.foxglove.settings:FoxgloveSettings",
        "services.foxglove.node:FoxgloveNode",
        "the cell and its 3D scene live in Foxglove (WebSocket server, loopback by default)",
    ),
    Kind(
        "ros2_bridge",
        "services.ros2_bridge.settings:Ros2BridgeSettings",
        "services.ros2_bridge.node:Ros2BridgeNode",
        "ROS 2 topics (rmw_zenoh's wire format) to and from the cell's streams",
    ),
)

#: The built-in kinds by name (every kind, plug-ins too: :func:`all_kinds`).
KINDS: dict[str, Kind] = {k.name: k for k in BUILTIN_KINDS}


def _entry_point_kinds() -> dict[str, Kind]:
    """Every kind the ``hricell.services`` entry points name (one :class:`Kind` or a
    sequence of them each).

    Raises:
        PluginError: An entry point does not load, names something else, or two
            name the same kind.
    """
    found: dict[str, tuple[Kind, str]] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        origin = f"{ep.dist.name if ep.dist else '?'}:{ep.name}"
        try:
            obj = ep.load()
        except Exception as exc:  # a broken plug-in must say which one it is
            raise PluginError(
                ENTRY_POINT_GROUP, ep.name, f"{ep.value} does not load: {exc}"
            ) from exc
        for item in obj if isinstance(obj, Sequence) else (obj,):
            if not isinstance(item, Kind):
                raise PluginError(
                    ENTRY_POINT_GROUP, ep.name, f"{ep.value} holds {item!r}, not a Kind"
                )
            if item.name in found:
                raise PluginError(
                    ENTRY_POINT_GROUP,
                    ep.name,
                    f"kind {item.name!r} is registered twice ({found[item.name][1]}, {origin})",
                )
            found[item.name] = (item, origin)
    return {name: k for name, (k, _) in found.items()}


@functools.cache
def all_kinds() -> dict[str, Kind]:
    """Every service kind: the ``hricell.services`` entry points' (the built-ins'
    among them once the package is installed)."""
    return _entry_point_kinds() or dict(KINDS)


def known_kinds() -> tuple[str, ...]:
    """Names of every service kind, sorted."""
    return tuple(sorted(all_kinds()))


def kind(name: str) -> Kind:
    """The :class:`Kind` called ``name`` (``KeyError`` if unknown)."""
    return all_kinds()[name]


def _load(ref: str) -> Any:
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


def config_type_for(name: str) -> type[Any]:
    """The settings struct of kind ``name``."""
    t: type[Any] = _load(kind(name).config)
    return t


def node_class_for(name: str) -> type[Any]:
    """The node class of kind ``name``."""
    t: type[Any] = _load(kind(name).node)
    return t
