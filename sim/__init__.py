"""The cell simulator: rendered depth cameras, the robot controller, people walking
with recorded Kinect motion, and the physical effect models (docs/simulator.md).

The names below load on first use: a tracker that reads a :class:`CameraSpec` from
``sim.scene`` does not load the engine (its compiled renderer, Pinocchio) with it.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["CameraSpec", "CellSim", "PersonSpec", "SimSettings", "run"]

_HOME = {
    "CameraSpec": "sim.scene",
    "PersonSpec": "sim.scene",
    "SimSettings": "sim.scene",
    "CellSim": "sim.engine",
    "run": "sim.engine",
}


def __getattr__(name: str) -> Any:
    if name not in _HOME:
        raise AttributeError(f"module 'sim' has no attribute {name!r}")
    return getattr(importlib.import_module(_HOME[name]), name)
