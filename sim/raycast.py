"""Analytic ray casting of spheres, capsules and boxes into depth, id and incidence buffers.

The cell is made of simple solids, so every ray-solid intersection is exact and
closed-form (this is what the depth tests compare against). Each solid only
touches the pixels inside its projected bounding box, so a frame costs in
proportion to the pixels the moving objects cover; the static room is rendered
once per camera and copied under them (composed by nearest depth).

Solids are rows of a float64 array (see :func:`pack`):
``[kind, object_id, material, radius, a(3), b(3), R(9), bound_radius]`` with
kind 0 = sphere (centre a), 1 = capsule (ends a, b), 2 = box (centre a,
half extents b, ``world_R_box`` R row-major).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from kinematics.jit import njit
from sim.ray_hits import capsule_span, hit_box, hit_capsule, hit_sphere, project_radius, sphere_box

__all__ = ["BOX", "CAPSULE", "ROW", "SPHERE", "Buffers", "Raycaster", "pack", "shade_rgb"]

Array = NDArray[np.float64]
SPHERE, CAPSULE, BOX = 0, 1, 2
ROW = 20


def pack(
    kind: int,
    object_id: int,
    material: int,
    a: Array,
    b: Array | None = None,
    radius: float = 0.0,
    rotation: Array | None = None,
) -> Array:
    """One solid as a row (world frame, metres)."""
    row = np.zeros(ROW)
    row[0], row[1], row[2], row[3] = kind, object_id, material, radius
    row[4:7] = a
    if b is not None:
        row[7:10] = b
    r = np.eye(3) if rotation is None else np.asarray(rotation)
    row[10:19] = r.ravel()
    if kind == SPHERE:
        row[19] = radius
    elif kind == CAPSULE:
        row[19] = 0.5 * float(np.linalg.norm(np.asarray(b) - np.asarray(a))) + radius
    else:
        row[19] = float(np.linalg.norm(np.asarray(b)))
    return row


@dataclass
class Buffers:
    """What one camera sees.

    Attributes:
        depth_m: Depth along the optical axis (inf = nothing), (H, W) float64.
        object_id: Id of the solid hit (-1 = nothing), (H, W) int32.
        material: Material of the solid hit (-1 = nothing), (H, W) int32.
        cos_incidence: |cos| of the angle between the ray and the surface normal, (H, W).
    """

    depth_m: Array
    object_id: NDArray[np.int32]
    material: NDArray[np.int32]
    cos_incidence: Array

    def copy_into(self, out: Buffers) -> Buffers:
        """Copy these buffers into ``out`` without allocating (fresh arrays each frame
        cost more in page faults than the copy itself)."""
        np.copyto(out.depth_m, self.depth_m)
        np.copyto(out.object_id, self.object_id)
        np.copyto(out.material, self.material)
        np.copyto(out.cos_incidence, self.cos_incidence)
        return out

    def copy(self) -> Buffers:
        """A deep copy."""
        return Buffers(
            self.depth_m.copy(),
            self.object_id.copy(),
            self.material.copy(),
            self.cos_incidence.copy(),
        )


@njit(cache=True, nogil=True)  # drawn on the simulator's render thread
def _render(
    rays: NDArray[np.float64],
    solids: NDArray[np.float64],
    a_cam: NDArray[np.float64],
    b_cam: NDArray[np.float64],
    rot_cam: NDArray[np.float64],
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    margin: float,
    depth: NDArray[np.float64],
    oid: NDArray[np.int32],
    mat: NDArray[np.int32],
    cosi: NDArray[np.float64],
    cull: bool,
) -> int:  # pragma: no cover - compiled
    height, width = depth.shape
    touched = 0
    for s in range(solids.shape[0]):
        row = solids[s]
        kind = int(row[0])
        a = a_cam[s]
        b = b_cam[s]
        r = row[3]
        # Pixel box: union of the boxes of the end spheres (a capsule lies in their
        # convex hull); spheres and boxes use their bounding sphere.
        if not cull:
            u0, u1, v0, v1 = 0, width - 1, 0, height - 1
        elif kind == CAPSULE:
            u0, u1, v0, v1 = sphere_box(a[0], a[1], a[2], r, fx, fy, cx, cy, width, height, margin)
            p0, p1, q0, q1 = sphere_box(b[0], b[1], b[2], r, fx, fy, cx, cy, width, height, margin)
            u0, u1, v0, v1 = min(u0, p0), max(u1, p1), min(v0, q0), max(v1, q1)
        else:
            u0, u1, v0, v1 = sphere_box(
                a[0], a[1], a[2], row[19], fx, fy, cx, cy, width, height, margin
            )
        if u0 > u1 or v0 > v1:
            continue
        rot = rot_cam[s]
        # Nearest possible depth of the solid (its bounding sphere's, or the capsule's ends').
        znear = min(a[2], b[2]) - r if kind == CAPSULE else a[2] - row[19]
        spans = kind == CAPSULE and cull and a[2] - r > 0.05 and b[2] - r > 0.05
        if spans:
            fmax = max(fx, fy)
            ua, va = fx * a[0] / a[2] + cx, fy * a[1] / a[2] + cy
            ub, vb = fx * b[0] / b[2] + cx, fy * b[1] / b[2] + cy
            rho = (
                max(
                    project_radius(a[0], a[1], a[2], r, fmax),
                    project_radius(b[0], b[1], b[2], r, fmax),
                )
                + margin
            )
        for v in range(v0, v1 + 1):
            r0, r1 = u0, u1
            if spans:
                lo, hi = capsule_span(float(v), ua, va, ub, vb, rho)
                if lo > hi:
                    continue
                r0 = max(u0, math.floor(lo))
                r1 = min(u1, math.ceil(hi))
            for u in range(r0, r1 + 1):
                if depth[v, u] < znear:
                    continue  # something nearer than any point of this solid is already there
                dx, dy, dz = rays[v, u, 0], rays[v, u, 1], rays[v, u, 2]
                if kind == SPHERE:
                    t, nx, ny, nz = hit_sphere(dx, dy, dz, a[0], a[1], a[2], r)
                elif kind == CAPSULE:
                    t, nx, ny, nz = hit_capsule(dx, dy, dz, a[0], a[1], a[2], b[0], b[1], b[2], r)
                else:
                    t, nx, ny, nz = hit_box(dx, dy, dz, a, b, rot)
                touched += 1
                if t <= 0.0:
                    continue
                z = t * dz
                if z < depth[v, u]:
                    depth[v, u] = z
                    oid[v, u] = int(row[1])
                    mat[v, u] = int(row[2])
                    cosi[v, u] = abs(nx * dx + ny * dy + nz * dz)
    return touched


class Raycaster:
    """Renders solids seen from one camera.

    Args:
        rays: Unit ray per pixel in the camera frame, (H, W, 3) (see ``pinhole.pixel_rays``).
        fx: Focal lengths and principal point, pixels (for the pixel boxes).
        fy: Focal length along y, pixels.
        cx: Principal point x, pixels.
        cy: Principal point y, pixels.
        margin_px: Extra pixels around each solid's box (lens distortion moves pixels).
    """

    def __init__(
        self, rays: Array, fx: float, fy: float, cx: float, cy: float, margin_px: float = 2.0
    ) -> None:
        self.rays = np.ascontiguousarray(rays, dtype=np.float64)
        self.fx, self.fy, self.cx, self.cy = fx, fy, cx, cy
        self.margin = margin_px
        self.height, self.width = rays.shape[:2]
        #: Ray-solid tests in the last render (the cost measure).
        self.last_tests = 0

    def empty(self) -> Buffers:
        """Buffers seeing nothing."""
        h, w = self.height, self.width
        return Buffers(
            np.full((h, w), np.inf),
            np.full((h, w), -1, np.int32),
            np.full((h, w), -1, np.int32),
            np.zeros((h, w)),
        )

    def render(
        self, solids: Array, camera_T_world: Array, onto: Buffers | None = None, cull: bool = True
    ) -> Buffers:
        """Cast ``solids`` (rows of :func:`pack`) from the camera; nearest hit wins.

        Args:
            solids: (N, ROW) solids in the world frame.
            camera_T_world: The camera's view transform.
            onto: Buffers to draw over (e.g. a copy of the static room); new ones if None.
            cull: Only cast the pixels each solid can cover (False casts every pixel
                against every solid: the reference the culling is tested against).
        """
        buf = onto if onto is not None else self.empty()
        if len(solids):
            solids = np.ascontiguousarray(solids, dtype=np.float64)
            r_cw, t_cw = camera_T_world[:3, :3], camera_T_world[:3, 3]
            kinds = solids[:, 0]
            a_cam = solids[:, 4:7] @ r_cw.T + t_cw
            # Capsule ends are points (move); box half extents are sizes (do not).
            b_cam = np.where(
                (kinds == CAPSULE)[:, None], solids[:, 7:10] @ r_cw.T + t_cw, solids[:, 7:10]
            )
            rot_cam = np.einsum("ij,njk->nik", r_cw, solids[:, 10:19].reshape(-1, 3, 3))
            # Front to back, so nearer solids hide farther ones before they are cast.
            near = np.where(kinds == CAPSULE, np.minimum(a_cam[:, 2], b_cam[:, 2]), a_cam[:, 2])
            order = np.argsort(near - solids[:, 19], kind="stable")
            solids, a_cam, b_cam, rot_cam = (
                solids[order],
                a_cam[order],
                b_cam[order],
                rot_cam[order],
            )
            self.last_tests = int(
                _render(
                    self.rays,
                    solids,
                    np.ascontiguousarray(a_cam),
                    np.ascontiguousarray(b_cam),
                    np.ascontiguousarray(rot_cam),
                    self.fx,
                    self.fy,
                    self.cx,
                    self.cy,
                    self.margin,
                    buf.depth_m,
                    buf.object_id,
                    buf.material,
                    buf.cos_incidence,
                    cull,
                )
            )
        return buf


@njit(cache=True, nogil=True)  # drawn on the simulator's render thread
def _shade(
    material: NDArray[np.int32],
    cosi: NDArray[np.float64],
    colours: NDArray[np.float64],
    out: NDArray[np.uint8],
) -> None:  # pragma: no cover - compiled
    height, width = material.shape
    for v in range(height):
        for u in range(width):
            m = material[v, u]
            if m < 0:
                out[v, u, 0] = out[v, u, 1] = out[v, u, 2] = 0
                continue
            k = 0.35 + 0.65 * cosi[v, u]  # ambient + Lambert with the light at the camera
            for c in range(3):
                x = colours[m, c] * k
                out[v, u, c] = 255 if x > 255.0 else int(x)


def shade_rgb(buf: Buffers, colours: NDArray[np.float64]) -> NDArray[np.uint8]:
    """An RGB image from the buffers: each material's colour, Lambert-shaded, (H, W, 3) uint8.

    Args:
        buf: Buffers rendered from the colour camera.
        colours: (materials, 3) colour per material id, 0-255.
    """
    out = np.empty((*buf.material.shape, 3), dtype=np.uint8)
    _shade(buf.material, buf.cos_incidence, np.ascontiguousarray(colours, dtype=np.float64), out)
    return out
