"""The bench row that weighs the simulator's analytic raycaster against open3d's
RaycastingScene: both see the same solids where they are, to the meshes' facets."""

from __future__ import annotations

import numpy as np
import pytest

from sensors.pinhole import Intrinsics, pixel_rays
from sim.raycast import BOX, CAPSULE, SPHERE, Raycaster, pack
from tools.bench.raycast_evaluate import compare_with_open3d

pytest.importorskip("open3d")


def test_the_same_solids_give_the_same_depths_to_the_facets() -> None:
    k = Intrinsics(width=160, height=120, fx=140.0, fy=140.0, cx=79.5, cy=59.5)
    rc = Raycaster(pixel_rays(k), k.fx, k.fy, k.cx, k.cy)
    solids = np.vstack(
        [
            pack(SPHERE, 1, 0, np.array([0.2, 0.0, 2.0]), radius=0.15),
            pack(CAPSULE, 2, 0, np.array([-0.4, -0.3, 2.5]), np.array([-0.2, 0.3, 2.4]), 0.08),
            pack(BOX, 3, 0, np.array([0.0, 0.35, 3.0]), np.array([0.3, 0.05, 0.2])),
        ]
    )
    c = compare_with_open3d(rc, np.eye(4), [solids, solids[:2]])
    assert c.frames == 2 and c.solids in (2, 3)
    assert c.ours_ms > 0 and c.open3d_ms >= c.open3d_cast_ms > 0
    # A 20-segment mesh is within a few per cent of the radius of the true surface.
    assert c.depth_error_median_m < 0.005 and c.depth_error_p99_m < 0.02
    assert c.pixels_disagree < 0.01
