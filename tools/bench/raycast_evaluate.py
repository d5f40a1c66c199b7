"""The simulator's analytic, culled ray casting (``sim.raycast``) against open3d's
``RaycastingScene`` on the same frames: the bench row that decides whether the
hand-written raycaster stays (docs/bench.md, "Why it is built this way").

open3d casts triangle meshes, so each frame's moving solids (the arm's capsules, the
people's capsules and spheres, the markers, the parts) are meshed (spheres and
cylinders at a documented resolution, boxes as boxes), put into a scene with its
bounding volume hierarchy, and every pixel's ray is cast; the room is drawn once, as
the simulator does, and the nearer hit wins. Both sides' work per frame is timed;
the depths are compared where both see a moving solid.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim.raycast import BOX, CAPSULE, SPHERE, Raycaster

__all__ = ["RESOLUTION", "RaycastComparison", "compare_with_open3d"]

Array = NDArray[np.float64]

#: Segments around a meshed sphere or cylinder (open3d's default, 20).
RESOLUTION = 20


@dataclass(frozen=True)
class RaycastComparison:
    """Median milliseconds per frame, and how far the depths agree.

    Attributes:
        frames: Frames cast.
        solids: Moving solids per frame.
        ours_ms: The simulator's culled analytic render of the moving solids.
        open3d_ms: Meshing them, building the scene and casting every pixel.
        open3d_cast_ms: The cast alone.
        depth_error_median_m: Median |depth difference| where both hit a moving solid.
        depth_error_p99_m: Its 99th percentile.
        pixels_disagree: Share of pixels one side sees a moving solid in and the other
            does not (the meshes' facets and silhouettes).
    """

    frames: int
    solids: int
    ours_ms: float
    open3d_ms: float
    open3d_cast_ms: float
    depth_error_median_m: float
    depth_error_p99_m: float
    pixels_disagree: float


def _meshes(solids: Array) -> list[Any]:
    """Each solid (rows of ``sim.raycast.pack``, world frame) as a legacy triangle mesh."""
    import open3d as o3d

    out: list[Any] = []
    for row in solids:
        kind, radius = int(row[0]), float(row[3])
        a, b = row[4:7], row[7:10]
        if kind == SPHERE:
            m = o3d.geometry.TriangleMesh.create_sphere(radius, RESOLUTION)
            out.append(m.translate(a))
        elif kind == CAPSULE:
            axis = b - a
            length = float(np.linalg.norm(axis))
            for end in (a, b):
                out.append(
                    o3d.geometry.TriangleMesh.create_sphere(radius, RESOLUTION).translate(end)
                )
            if length > 1e-9:
                cyl = o3d.geometry.TriangleMesh.create_cylinder(radius, length, RESOLUTION)
                z = axis / length
                x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
                x /= np.linalg.norm(x)
                r = np.column_stack([x, np.cross(z, x), z])
                out.append(cyl.rotate(r, center=(0, 0, 0)).translate(0.5 * (a + b)))
        elif kind == BOX:
            half = b
            m = o3d.geometry.TriangleMesh.create_box(*(2.0 * half))
            m.translate(-half)
            out.append(m.rotate(row[10:19].reshape(3, 3), center=(0, 0, 0)).translate(a))
    return out


def compare_with_open3d(
    rc: Raycaster, camera_T_world: Array, frames: list[Array]
) -> RaycastComparison:
    """Both renderers on each frame's moving solids (``frames``: (N, ROW) arrays)."""
    import open3d as o3d

    world_T_camera = np.linalg.inv(camera_T_world)
    dirs = rc.rays.reshape(-1, 3) @ world_T_camera[:3, :3].T
    origin = np.broadcast_to(world_T_camera[:3, 3], dirs.shape)
    rays = o3d.core.Tensor.from_numpy(np.ascontiguousarray(np.hstack([origin, dirs]), np.float32))
    z_per_t = rc.rays.reshape(-1, 3)[:, 2]  # unit rays: depth along the axis = t * z
    ours_t, theirs_t, cast_t, errors, disagree = [], [], [], [], []
    rc.render(frames[0], camera_T_world)  # kernels loaded before timing
    for solids in frames:
        t0 = time.perf_counter()
        ours = rc.render(solids, camera_T_world).depth_m
        t1 = time.perf_counter()
        scene = o3d.t.geometry.RaycastingScene()
        for m in _meshes(solids):
            scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
        t2 = time.perf_counter()
        hit = scene.cast_rays(rays)["t_hit"].numpy().astype(np.float64)
        t3 = time.perf_counter()
        theirs = (hit * z_per_t).reshape(ours.shape)
        ours_t.append(t1 - t0)
        theirs_t.append(t3 - t1)
        cast_t.append(t3 - t2)
        a, b = np.isfinite(ours), np.isfinite(theirs)
        both = a & b
        errors.append(np.abs(ours[both] - theirs[both]))
        disagree.append(float(np.mean(a != b)))
    err = np.concatenate(errors) if errors else np.zeros(1)
    return RaycastComparison(
        frames=len(frames),
        solids=int(np.median([len(s) for s in frames])),
        ours_ms=float(np.median(ours_t)) * 1e3,
        open3d_ms=float(np.median(theirs_t)) * 1e3,
        open3d_cast_ms=float(np.median(cast_t)) * 1e3,
        depth_error_median_m=float(np.median(err)),
        depth_error_p99_m=float(np.quantile(err, 0.99)),
        pixels_disagree=float(np.mean(disagree)),
    )
