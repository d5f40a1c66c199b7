"""The camera frames of a cell, for its scene's transforms."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

from kinematics.transforms import invert_transform
from sensors.camera import CameraMount

__all__ = ["camera_frames"]


def camera_frames(mounts: Iterable[CameraMount]) -> dict[str, tuple[str, NDArray[np.float64]]]:
    """Each camera's depth frame in ``base`` and its colour frame in the depth frame, by
    the frame names the camera streams' messages carry (``<name>_depth``,
    ``<name>_rgb``): ``{child: (parent, parent_T_child)}``. A camera named twice (the
    simulator's and a tracker's copy of its mount) is taken once, the first time."""
    out: dict[str, tuple[str, NDArray[np.float64]]] = {}
    for m in mounts:
        depth = f"{m.name}_depth"
        if depth in out:
            continue
        out[depth] = ("base", m.base_T_depth())
        out[f"{m.name}_rgb"] = (depth, invert_transform(m.rgb_from_depth().matrix()))
    return out
