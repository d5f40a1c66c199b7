"""Viewer node: the bus in, a meshcat scene out (``hricell view`` or a ``viewer`` service).

meshcat's server runs as a child process (``services/viewer/server.py``) whose web
page listens on loopback only unless ``bind`` says otherwise
(``http://127.0.0.1:<port>/static/``, the first free port from 7000); the URL is in
this service's heartbeat and its log.
"""

from __future__ import annotations

import time
from typing import Any

import meshcat
import meshcat.geometry as mg
import numpy as np

from bus import BaseBus
from bus.messages import ArParts, JointState, Message, RealParts, Skeletons, SpeedOverride
from bus.messages.base import MAX_CELL_COORD_M
from kinematics import load_robot_config
from services.runtime.node import Node, Outputs, ServiceContext
from services.viewer.core import SceneOp, ViewerCore, ViewerSettings
from services.viewer.server import start_server

__all__ = ["ViewerNode", "apply_ops"]


def _material(op: SceneOp) -> Any:
    return mg.MeshLambertMaterial(
        color=op.colour,
        opacity=op.opacity,
        transparent=op.opacity < 1.0,
        depthWrite=op.opacity >= 1,
    )


def apply_ops(vis: Any, ops: list[SceneOp]) -> None:
    """Send scene operations to a meshcat visualizer."""
    for op in ops:
        node = vis[op.path]
        if op.op == "delete":
            node.delete()
        elif op.op == "transform":
            node.set_transform(op.transform)
        elif op.shape == "box":
            node.set_object(mg.Box(list(op.size)), _material(op))
        elif op.shape == "sphere":
            node.set_object(mg.Sphere(op.size[0]), _material(op))
        elif op.shape == "cylinder":
            node.set_object(mg.Cylinder(op.size[0], op.size[1]), _material(op))


class ViewerNode(Node):
    """Feeds :class:`ViewerCore` and draws its frames."""

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        super().__init__(ctx, bus)
        self.settings: ViewerSettings = ctx.settings
        self.core = ViewerCore(load_robot_config(ctx.resolve(self.settings.robot)), self.settings)
        self.tick_period_s = 1.0 / self.settings.rate_hz
        # Our own meshcat server: meshcat's binds every interface (services/viewer/server.py).
        self.server, zmq_url, self.url = start_server(self.settings.bind)
        self.vis = meshcat.Visualizer(zmq_url=zmq_url)
        self.vis.delete()
        # Look at the table from the front-right, above (meshcat's camera frame is y-up:
        # base (x, y, z) is (x, z, -y) there), orbiting around the cell's centre.
        target = np.eye(4)
        target[:3, 3] = (0.4, 0.0, 0.3)
        self.vis["/Cameras/default"].set_transform(target)
        self.vis["/Cameras/default/rotated/<object>"].set_property("position", [2.6, 1.6, 2.2])
        self.log.info(f"cell viewer at {self.url}")
        self._keys: dict[str, type[Message]] = {
            bus.key(self.settings.joint_state_stream): JointState,
            bus.key(self.settings.skeletons_stream): Skeletons,
            bus.key("safety/speed_override"): SpeedOverride,
            bus.key("ar/parts"): ArParts,
            bus.key("ar/real_parts"): RealParts,
        }
        self.frames = 0

    def inputs(self) -> dict[str, type[Message]]:
        return dict(self._keys)

    def on_message(self, key: str, msg: Message) -> Outputs:
        if isinstance(msg, JointState):
            self.core.on_joint_state(msg)
        elif isinstance(msg, Skeletons):
            # Finite but absurd positions (1e200 m) overflow the drawing's arithmetic.
            far = [
                p.track_id
                for p in msg.people
                if any(abs(c) > MAX_CELL_COORD_M for j in p.joints for c in j.position_m)
            ]
            if far:
                self.bus.rejects.reject(key, f"people {far}: a joint beyond {MAX_CELL_COORD_M} m")
                return ()
            self.core.on_skeletons(msg)
        elif isinstance(msg, SpeedOverride):
            self.core.on_override(msg)
        elif isinstance(msg, ArParts):
            # The schema does not bound colours; meshcat cannot send one past 24 bits
            # (and would fail every frame after): refuse the message, counted.
            bad = [p.part_id for p in msg.parts if not all(0 <= c <= 255 for c in p.colour_rgb)]
            if bad:
                self.bus.rejects.reject(key, f"parts {bad}: colour_rgb outside 0..255")
                return ()
            # Not refused at decode: the AR overlay builds held parts from hand positions,
            # and a part must not fail to construct there (it would stop the service).
            far = [
                p.part_id
                for p in msg.parts
                if any(abs(c) > MAX_CELL_COORD_M for c in (*p.position_m, *p.size_m))
            ]
            if far:
                self.bus.rejects.reject(key, f"parts {far}: beyond {MAX_CELL_COORD_M} m")
                return ()
            self.core.on_parts(msg)
        elif isinstance(msg, RealParts):
            self.core.on_real_parts(msg)
        return ()

    def on_tick(self, now_ns: int) -> Outputs:
        apply_ops(self.vis, self.core.frame(time.time_ns()))
        self.frames += 1
        return ()

    def status(self) -> tuple[str, str]:
        return "ok", f"viewer at {self.url}; {self.core.tracked()} people"

    def close(self) -> None:
        self.server.kill()
        self.server.wait(5)
