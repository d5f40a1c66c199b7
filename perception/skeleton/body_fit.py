"""The body tree fitted to a person's points, one frame: Gauss-Newton on the
point-to-capsule-surface residuals.

A fit moves the 17 joints to minimise the distance of every cloud point to the
surface of its nearest capsule (Huber-weighted, the bone lengths as stiff residuals
and the prediction as a weak prior), then puts each child back at its bone's length
from its parent, root outwards, and applies the joint limits (neck, girdles): the
result is always a pose of the tree. A camera sees only the near side of a limb,
so a point is a residual to the *camera-facing* half of the capsule surface: a
capsule cannot settle in front of its points.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from kinematics.jit import njit
from kinematics.sym3 import inverse3
from perception.skeleton.body_model import (
    CAPSULES,
    GIRDLE_BELOW,
    GIRDLE_JOINTS,
    GIRDLE_PARENTS,
    MODEL_JOINTS,
    PARENT,
    BodySettings,
    enforce_lengths_inplace,
    girdle_directions,
    limit_girdle_inplace,
    limit_head_inplace,
)

__all__ = ["BodyFit", "fit_body"]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]
_CAP_A = np.array([c[0] for c in CAPSULES], dtype=np.int64)
_CAP_B = np.array([c[1] for c in CAPSULES], dtype=np.int64)
_CAP_R = np.array([c[2] for c in CAPSULES])


def _elimination(parent: IntArray, cap_a: IntArray, cap_b: IntArray) -> tuple[IntArray, IntArray]:
    """The order in which :func:`_solve_blocks` eliminates the joints (leaves first) and,
    for each joint, the joints still in the system when it goes (-1 padded; fill-in
    included, though the body tree with its pelvis capsule has none)."""
    nj = len(parent)
    adj = np.zeros((nj, nj), dtype=bool)
    for a, b in [(j, int(parent[j])) for j in range(nj) if parent[j] >= 0] + list(
        zip(cap_a.tolist(), cap_b.tolist(), strict=True)
    ):
        adj[a, b] = adj[b, a] = True
    depth = np.zeros(nj, dtype=np.int64)
    for j in range(nj):
        k = j
        while parent[k] >= 0:
            depth[j] += 1
            k = int(parent[k])
    order = np.argsort(-depth, kind="stable")
    gone = np.zeros(nj, dtype=bool)
    nbr = np.full((nj, nj), -1, dtype=np.int64)
    for j in order:
        left = [int(a) for a in np.flatnonzero(adj[j] & ~gone) if a != j]
        nbr[j, : len(left)] = left
        for a in left:  # eliminating j couples its neighbours
            for b in left:
                adj[a, b] = True
        gone[j] = True
    return order.astype(np.int64), nbr


_ORDER, _NBR = _elimination(PARENT, _CAP_A, _CAP_B)
#: Index into the 6 stored entries of a symmetric 3x3 matrix (xx, xy, xz, yy, yz, zz).
_SYM = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]], dtype=np.int64)


@njit(cache=True)
def _normal_equations(
    pts: Array,
    x: Array,
    cap_a: IntArray,
    cap_b: IntArray,
    cap_r: Array,
    cam: Array,
    max_res: float,
    huber: float,
    h: Array,
    g: Array,
    support: Array,
    last: IntArray,
) -> float:  # pragma: no cover - compiled
    """Accumulate J^T W J and J^T W r of the point-to-surface residuals; returns the cost.

    ``last`` holds each point's capsule of the previous call (or -1) and is updated:
    that capsule is tried first, so the bound below skips most of the others. A
    capsule is skipped when even its bounding sphere is farther than the best
    residual so far (or than ``max_res``): ``|res| >= d - r >= |p - centre| - half
    length - r``. It could not have been chosen, so the result is the same as
    trying every capsule.
    """
    n = pts.shape[0]
    k = cap_a.shape[0]
    cost = 0.0
    acc = np.zeros((k, 3, 6))
    # Each capsule's centre and the reach of its bounding sphere (half length + r).
    cen = np.empty((k, 3))
    reach = np.empty(k)
    for c in range(k):
        a, b = cap_a[c], cap_b[c]
        hx = 0.5 * (x[b, 0] - x[a, 0])
        hy = 0.5 * (x[b, 1] - x[a, 1])
        hz = 0.5 * (x[b, 2] - x[a, 2])
        cen[c, 0], cen[c, 1], cen[c, 2] = x[a, 0] + hx, x[a, 1] + hy, x[a, 2] + hz
        reach[c] = math.sqrt(hx * hx + hy * hy + hz * hz) + cap_r[c]
    for i in range(n):
        px, py, pz = pts[i, 0], pts[i, 1], pts[i, 2]
        best = 1e9
        bc = -1
        bt = 0.0
        bres = 0.0
        bnx = bny = bnz = 0.0
        first = last[i]
        for m in range(-1, k):
            if m < 0:
                if first < 0:
                    continue
                c = first
            else:
                c = m
                if c == first:
                    continue
                bound = min(best, max_res) + reach[c]
                ox, oy, oz = px - cen[c, 0], py - cen[c, 1], pz - cen[c, 2]
                if ox * ox + oy * oy + oz * oz > bound * bound:
                    continue
            a, b = cap_a[c], cap_b[c]
            ax, ay, az = x[a, 0], x[a, 1], x[a, 2]
            dx, dy, dz = x[b, 0] - ax, x[b, 1] - ay, x[b, 2] - az
            ll = dx * dx + dy * dy + dz * dz
            t = 0.0
            if ll > 1e-12:
                t = ((px - ax) * dx + (py - ay) * dy + (pz - az) * dz) / ll
                t = min(1.0, max(0.0, t))
            qx, qy, qz = ax + t * dx, ay + t * dy, az + t * dz
            ex, ey, ez = px - qx, py - qy, pz - qz
            d = math.sqrt(ex * ex + ey * ey + ez * ez) + 1e-9
            # The camera-facing half: a point behind the axis pulls the axis back past it.
            vx, vy, vz = cam[0] - qx, cam[1] - qy, cam[2] - qz
            sgn = 1.0 if ex * vx + ey * vy + ez * vz >= 0.0 else -1.0
            res = sgn * d - cap_r[c]
            if abs(res) < best:
                best = abs(res)
                bc, bt, bres = c, t, res
                bnx, bny, bnz = sgn * ex / d, sgn * ey / d, sgn * ez / d
        last[i] = bc
        if bc < 0 or best > max_res:
            continue
        w = 1.0 if best <= huber else huber / best
        cost += w * bres * bres
        a, b = cap_a[bc], cap_b[bc]
        support[a] += 1.0 - bt
        support[b] += bt
        # d res / d x_a = -(1 - t) n, d res / d x_b = -t n: the point adds
        # (1 - t)^2, t^2 and t (1 - t) times w n n^T to the capsule's (a, a), (b, b) and
        # (a, b) blocks. Summed per capsule (the 6 entries of the symmetric n n^T) and
        # put into ``h`` once, after the points.
        ja, jb = -(1.0 - bt), -bt
        nv = (bnx, bny, bnz)
        for p in range(3):
            g[3 * a + p] += w * ja * nv[p] * bres
            g[3 * b + p] += w * jb * nv[p] * bres
        m0, m1, m2 = w * bnx * bnx, w * bnx * bny, w * bnx * bnz
        m3, m4, m5 = w * bny * bny, w * bny * bnz, w * bnz * bnz
        for blk, f in ((0, ja * ja), (1, jb * jb), (2, ja * jb)):
            acc[bc, blk, 0] += f * m0
            acc[bc, blk, 1] += f * m1
            acc[bc, blk, 2] += f * m2
            acc[bc, blk, 3] += f * m3
            acc[bc, blk, 4] += f * m4
            acc[bc, blk, 5] += f * m5
    for c in range(k):
        a, b = cap_a[c], cap_b[c]
        for blk in range(3):
            r0, c0 = (
                (3 * a, 3 * a) if blk == 0 else ((3 * b, 3 * b) if blk == 1 else (3 * a, 3 * b))
            )
            for p in range(3):
                for q in range(3):
                    v = acc[c, blk, _SYM[p, q]]
                    h[r0 + p, c0 + q] += v
                    if blk == 2:
                        h[c0 + q, r0 + p] += v
    return cost


@njit(cache=True)
def _inverse3(m: Array, out: Array) -> bool:  # pragma: no cover - compiled
    """``out`` = the inverse of the symmetric 3x3 ``m``; False (``out`` zero) unless it is
    positive definite enough to invert."""
    det = inverse3(m, out)
    if not (det > 1e-300 and m[0, 0] > 0.0):
        out[:] = 0.0
        return False
    return True


@njit(cache=True)
def _solve_blocks(
    h: Array, g: Array, order: IntArray, nbr: IntArray, out: Array
) -> None:  # pragma: no cover - compiled
    """``out`` = ``h^-1 g`` for the fit's block-sparse ``h`` (3x3 blocks, nonzero only
    between joints that share a capsule or a bone), by block elimination in ``order``
    (leaves first: no fill-in). ``h`` and ``g`` are overwritten. It is what
    ``np.linalg.solve`` gives, to rounding, at a fraction of the work of the dense
    51x51 solve (docs/bench.md). A joint whose block cannot be inverted (nothing
    holds it) does not move."""
    nj = order.shape[0]
    inv = np.empty((nj, 3, 3))
    blk = np.empty((3, 3))
    lm = np.empty((3, 3))
    for e in range(nj):
        j = order[e]
        for p in range(3):
            for q in range(3):
                blk[p, q] = h[3 * j + p, 3 * j + q]
        _inverse3(blk, inv[j])
        for u in range(nj):
            a = nbr[j, u]
            if a < 0:
                break
            # lm = H[a, j] inv_j; then H[a, b] -= lm H[j, b] and g[a] -= lm g[j].
            for p in range(3):
                for q in range(3):
                    acc = 0.0
                    for r in range(3):
                        acc += h[3 * a + p, 3 * j + r] * inv[j, r, q]
                    lm[p, q] = acc
            for v in range(nj):
                b = nbr[j, v]
                if b < 0:
                    break
                for p in range(3):
                    for q in range(3):
                        acc = 0.0
                        for r in range(3):
                            acc += lm[p, r] * h[3 * j + r, 3 * b + q]
                        h[3 * a + p, 3 * b + q] -= acc
            for p in range(3):
                acc = 0.0
                for r in range(3):
                    acc += lm[p, r] * g[3 * j + r]
                g[3 * a + p] -= acc
    rhs = np.empty(3)
    for e in range(nj - 1, -1, -1):
        j = order[e]
        for p in range(3):
            rhs[p] = g[3 * j + p]
        for u in range(nj):
            a = nbr[j, u]
            if a < 0:
                break
            for p in range(3):
                for q in range(3):
                    rhs[p] -= h[3 * j + p, 3 * a + q] * out[3 * a + q]
        for p in range(3):
            out[3 * j + p] = inv[j, p, 0] * rhs[0] + inv[j, p, 1] * rhs[1] + inv[j, p, 2] * rhs[2]


class BodyFit:
    """One fitted frame: joints (J, 3), their support (points near each joint's
    capsules, J) and the final cost per point."""

    def __init__(self, x: Array, support: Array, cost: float) -> None:
        self.x = x
        self.support = support
        self.cost = cost


def fit_body(
    points_m: Array,
    x0: Array,
    lengths: Array | None,
    camera_m: Array,
    s: BodySettings,
    iterations: int,
) -> BodyFit:
    """Fit the tree to ``points_m`` (N, 3) from ``x0`` (J, 3).

    Args:
        points_m: The person's points, base frame.
        x0: Start pose (also the prior).
        lengths: Bone lengths to hold (None: free, while a new person's are measured).
        camera_m: The camera centre, base frame (which side of a capsule it sees).
        s: Settings.
        iterations: Gauss-Newton iterations.
    """
    nj = len(MODEL_JOINTS)
    x = np.array(x0, dtype=float)
    pts = np.ascontiguousarray(points_m, dtype=float)
    cam = np.ascontiguousarray(camera_m, dtype=float)
    held = np.asarray(lengths, dtype=float) if lengths is not None else np.zeros(0)
    support = np.zeros(nj)
    head = math.radians(s.max_head_bend_deg)
    girdle = math.radians(s.max_girdle_deg)
    cost = _iterate(
        pts,
        x,
        held,
        cam,
        iterations,
        s.max_residual_m,
        s.huber_m,
        s.length_weight,
        s.prior_weight,
        math.cos(head),
        math.sin(head),
        s.max_girdle_deg > 0,
        girdle_directions(s),
        math.cos(girdle),
        math.sin(girdle),
        support,
    )
    return BodyFit(x, support, cost / max(len(pts), 1))


@njit(cache=True, nogil=True)
def _iterate(
    pts: Array,
    x: Array,
    held: Array,
    cam: Array,
    iterations: int,
    max_res: float,
    huber: float,
    length_weight: float,
    prior_weight: float,
    cos_head: float,
    sin_head: float,
    limit_girdle: bool,
    girdle_ref: Array,
    cos_girdle: float,
    sin_girdle: float,
    support: Array,
) -> float:  # pragma: no cover - compiled
    """The Gauss-Newton iterations on ``x`` (in place; ``held`` empty: lengths free);
    fills ``support`` and returns the last iteration's cost. One compiled loop: the
    per-iteration Python calls cost as much as the normal equations."""
    nj = x.shape[0]
    x0 = x.copy()
    h = np.empty((3 * nj, 3 * nj))
    g = np.empty(3 * nj)
    step = np.empty(3 * nj)
    cost = 0.0
    last = np.full(pts.shape[0], -1, dtype=np.int64)
    for _ in range(iterations):
        h[:] = 0.0
        g[:] = 0.0
        support[:] = 0.0
        cost = _normal_equations(
            pts, x, _CAP_A, _CAP_B, _CAP_R, cam, max_res, huber, h, g, support, last
        )
        if held.shape[0] > 0:
            _length_terms(x, held, PARENT, length_weight, h, g)
        for i in range(3 * nj):
            h[i, i] += prior_weight
        d = x - x0
        for j in range(nj):
            for a in range(3):
                g[3 * j + a] += prior_weight * d[j, a]
        _solve_blocks(h, g, _ORDER, _NBR, step)
        for j in range(nj):
            for a in range(3):
                x[j, a] -= step[3 * j + a]
        if held.shape[0] > 0:
            enforce_lengths_inplace(x, held, PARENT)
        limit_head_inplace(x, cos_head, sin_head)
        if limit_girdle:
            limit_girdle_inplace(
                x,
                girdle_ref,
                GIRDLE_JOINTS,
                GIRDLE_PARENTS,
                GIRDLE_BELOW,
                cos_girdle,
                sin_girdle,
            )
    return cost


@njit(cache=True)
def _length_terms(
    x: Array, lengths: Array, parent: IntArray, w: float, h: Array, g: Array
) -> None:  # pragma: no cover - compiled
    """Add the bone-length residuals (weight ``w``) to J^T W J and J^T W r."""
    for j in range(1, x.shape[0]):
        p = parent[j]
        d = x[j] - x[p]
        n = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) + 1e-9
        r = n - lengths[j]
        for a in range(3):
            ua = d[a] / n
            g[3 * j + a] += w * ua * r
            g[3 * p + a] -= w * ua * r
            for b in range(3):
                uu = w * ua * d[b] / n
                h[3 * j + a, 3 * j + b] += uu
                h[3 * p + a, 3 * p + b] += uu
                h[3 * j + a, 3 * p + b] -= uu
                h[3 * p + a, 3 * j + b] -= uu
