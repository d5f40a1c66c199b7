"""Closed-form ray intersections with spheres, capsules and boxes, and the projected
bounds that limit a solid to the pixels it can cover (compiled; used by
:mod:`sim.raycast`)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from kinematics.jit import njit

__all__ = ["capsule_span", "hit_box", "hit_capsule", "hit_sphere", "project_radius", "sphere_box"]

Array = NDArray[np.float64]


@njit(cache=True)
def hit_sphere(
    dx: float, dy: float, dz: float, cx: float, cy: float, cz: float, r: float
) -> tuple[float, float, float, float]:  # pragma: no cover - compiled
    b = dx * cx + dy * cy + dz * cz
    c = cx * cx + cy * cy + cz * cz - r * r
    h = b * b - c
    if h < 0.0:
        return -1.0, 0.0, 0.0, 0.0
    t = b - math.sqrt(h)
    if t <= 0.0:
        return -1.0, 0.0, 0.0, 0.0
    return t, (t * dx - cx) / r, (t * dy - cy) / r, (t * dz - cz) / r


@njit(cache=True)
def hit_capsule(
    dx: float,
    dy: float,
    dz: float,
    ax: float,
    ay: float,
    az: float,
    bx: float,
    by: float,
    bz: float,
    r: float,
) -> tuple[float, float, float, float]:  # pragma: no cover - compiled
    # Inigo Quilez's ray-capsule intersection, ray origin at the camera (0, 0, 0).
    bax, bay, baz = bx - ax, by - ay, bz - az
    oax, oay, oaz = -ax, -ay, -az
    baba = bax * bax + bay * bay + baz * baz
    bard = bax * dx + bay * dy + baz * dz
    baoa = bax * oax + bay * oay + baz * oaz
    rdoa = dx * oax + dy * oay + dz * oaz
    oaoa = oax * oax + oay * oay + oaz * oaz
    a = baba - bard * bard
    b = baba * rdoa - baoa * bard
    c = baba * oaoa - baoa * baoa - r * r * baba
    if baba < 1e-18 or abs(a) < 1e-18:
        # Degenerate capsule (a sphere), or a ray along the axis: the nearer end sphere.
        ta, nax, nay, naz = hit_sphere(dx, dy, dz, ax, ay, az, r)
        tb, nbx, nby, nbz = hit_sphere(dx, dy, dz, bx, by, bz, r)
        if tb > 0.0 and (ta <= 0.0 or tb < ta):
            return tb, nbx, nby, nbz
        return ta, nax, nay, naz
    h = b * b - a * c
    if h >= 0.0:
        t = (-b - math.sqrt(h)) / a
        y = baoa + t * bard
        if 0.0 < y < baba and t > 0.0:
            # Body of the cylinder: normal from the axis.
            px, py, pz = t * dx - ax, t * dy - ay, t * dz - az
            k = y / baba
            nx, ny, nz = px - bax * k, py - bay * k, pz - baz * k
            return t, nx / r, ny / r, nz / r
        # Caps: the sphere at the end the hit falls beyond.
        if y <= 0.0:
            return hit_sphere(dx, dy, dz, ax, ay, az, r)
        return hit_sphere(dx, dy, dz, bx, by, bz, r)
    return -1.0, 0.0, 0.0, 0.0


@njit(cache=True)
def hit_box(
    dx: float,
    dy: float,
    dz: float,
    c: NDArray[np.float64],
    h: NDArray[np.float64],
    rot: NDArray[np.float64],
) -> tuple[float, float, float, float]:  # pragma: no cover - compiled
    # Ray in the box frame: origin o = R^T (0 - c), direction R^T d.
    o = np.empty(3)
    d = np.empty(3)
    for i in range(3):
        o[i] = -(rot[0, i] * c[0] + rot[1, i] * c[1] + rot[2, i] * c[2])
        d[i] = rot[0, i] * dx + rot[1, i] * dy + rot[2, i] * dz
    tmin, tmax = -1e30, 1e30
    axis, sign = -1, 0.0
    for i in range(3):
        if abs(d[i]) < 1e-15:
            if o[i] < -h[i] or o[i] > h[i]:
                return -1.0, 0.0, 0.0, 0.0
            continue
        t1 = (-h[i] - o[i]) / d[i]
        t2 = (h[i] - o[i]) / d[i]
        s = -1.0
        if t1 > t2:
            t1, t2 = t2, t1
            s = 1.0
        if t1 > tmin:
            tmin, axis, sign = t1, i, s
        tmax = min(tmax, t2)
        if tmin > tmax:
            return -1.0, 0.0, 0.0, 0.0
    if tmin <= 0.0 or axis < 0:
        return -1.0, 0.0, 0.0, 0.0
    # Normal of the entry face, back in the camera frame.
    return tmin, sign * rot[0, axis], sign * rot[1, axis], sign * rot[2, axis]


@njit(cache=True)
def sphere_box(
    x: float,
    y: float,
    z: float,
    bound: float,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    width: int,
    height: int,
    margin: float,
) -> tuple[int, int, int, int]:  # pragma: no cover - compiled
    """Conservative pixel box (u0, u1, v0, v1) of a sphere; empty if u0 > u1."""
    if z - bound <= 0.05:  # touches or is behind the camera: whole image
        return 0, width - 1, 0, height - 1
    zn, zf = z - bound, z + bound
    u_lo = fx * min((x - bound) / zn, (x - bound) / zf) + cx
    u_hi = fx * max((x + bound) / zn, (x + bound) / zf) + cx
    v_lo = fy * min((y - bound) / zn, (y - bound) / zf) + cy
    v_hi = fy * max((y + bound) / zn, (y + bound) / zf) + cy
    return (
        max(0, math.floor(u_lo - margin)),
        min(width - 1, math.ceil(u_hi + margin)),
        max(0, math.floor(v_lo - margin)),
        min(height - 1, math.ceil(v_hi + margin)),
    )


@njit(cache=True)
def capsule_span(
    v: float, ua: float, va: float, ub: float, vb: float, rho: float
) -> tuple[float, float]:  # pragma: no cover - compiled
    """The u-interval of row ``v`` inside the 2D stadium around segment (ua, va)-(ub, vb)
    with radius ``rho`` (pixels); (1, 0) if the row misses it. The stadium is convex, so
    the interval is the hull of the row's pieces in the two end discs and the band."""
    lo, hi = 1e30, -1e30
    for cu, cv in ((ua, va), (ub, vb)):
        dv = v - cv
        if abs(dv) <= rho:
            w = math.sqrt(rho * rho - dv * dv)
            lo, hi = min(lo, cu - w), max(hi, cu + w)
    dx, dy = ub - ua, vb - va
    length2 = dx * dx + dy * dy
    if length2 > 1e-12:
        length = math.sqrt(length2)
        # Perpendicular distance to the line <= rho.
        if abs(dy) > 1e-9 * length:
            uc = ua + (v - va) * dx / dy
            w = rho * length / abs(dy)
            b_lo, b_hi = uc - w, uc + w
        elif abs(v - va) <= rho:
            b_lo, b_hi = -1e30, 1e30
        else:
            b_lo, b_hi = 1e30, -1e30
        # Projection onto the segment within [0, 1].
        if abs(dx) > 1e-9 * length:
            t0u = ua - (v - va) * dy / dx
            t1u = ua + (length2 - (v - va) * dy) / dx
            s_lo, s_hi = min(t0u, t1u), max(t0u, t1u)
        else:
            t = (v - va) * dy / length2
            s_lo, s_hi = (-1e30, 1e30) if 0.0 <= t <= 1.0 else (1e30, -1e30)
        lo_b, hi_b = max(b_lo, s_lo), min(b_hi, s_hi)
        if lo_b <= hi_b:
            lo, hi = min(lo, lo_b), max(hi, hi_b)
    if lo > hi:
        return 1.0, 0.0
    return lo, hi


@njit(cache=True)
def project_radius(x: float, y: float, z: float, r: float, f: float) -> float:  # pragma: no cover
    """A conservative image radius (px) of a sphere: larger off-axis, where its
    projection stretches into an ellipse."""
    return f * r / (z - r) * (1.0 + (x * x + y * y) / (z * z))
