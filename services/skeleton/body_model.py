"""The body as a kinematic tree of capsules, fitted to a person's point cloud each frame.

Seed 002: "a human body can be modeled like some interconnected robots". The
tree is rooted at ``spine_base``; each of its 16 bones is a rigid link of a length
estimated per person, and 15 of them carry the capsules of ``kinematics.body``
(the shapes the simulator renders and the safety core measures). A fit moves the
17 joints to minimise the distance of every cloud point to the surface of its
nearest capsule (Gauss-Newton, Huber-weighted, the bone lengths as stiff
residuals and the prediction as a weak prior), then puts each child back at its
bone's length from its parent, root outwards: the result is always a pose of the
tree. A camera sees only the near side of a limb, so a point is a residual to the
*camera-facing* half of the capsule surface: a capsule cannot settle in front of
its points.

The fit starts from the previous frame moved by the filter's velocities. A new
person starts from a standing template scaled to the blob's height and facing the
camera. Not built yet: re-seeding limbs on the blob's geodesic extremities, so a
person who enters with an arm far from the template's (raised above the head, say)
is fitted badly on that arm until it comes near the template's.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
from numba import njit
from numpy.typing import NDArray

from kinematics.body import BONES
from sim.people import standing_pose

__all__ = [
    "CAPSULES",
    "MIRROR",
    "MODEL_JOINTS",
    "PARENT",
    "BodyFit",
    "BodySettings",
    "fit_body",
    "template_pose",
    "tree_lengths",
]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: The tree's joints, root first, each after its parent.
MODEL_JOINTS: tuple[str, ...] = (
    "spine_base",
    "spine_shoulder",
    "head",
    "shoulder_left",
    "elbow_left",
    "wrist_left",
    "hand_left",
    "shoulder_right",
    "elbow_right",
    "wrist_right",
    "hand_right",
    "hip_left",
    "knee_left",
    "ankle_left",
    "hip_right",
    "knee_right",
    "ankle_right",
)
_J = {n: i for i, n in enumerate(MODEL_JOINTS)}
#: Parent joint index of each joint (-1 for the root).
PARENT = np.array(
    [-1, 0, 1, 1, 3, 4, 5, 1, 7, 8, 9, 0, 11, 12, 0, 14, 15],
    dtype=np.int64,
)
#: Capsules as (joint a, joint b, radius): the bones of ``kinematics.body``.
CAPSULES: tuple[tuple[int, int, float], ...] = tuple((_J[a], _J[b], r) for _, a, b, r in BONES)
_CAP_A = np.array([c[0] for c in CAPSULES], dtype=np.int64)
_CAP_B = np.array([c[1] for c in CAPSULES], dtype=np.int64)
_CAP_R = np.array([c[2] for c in CAPSULES])
#: Left/right joint pairs (the same bone lengths; swapped when a person turns round).
MIRROR = np.array(
    [
        _J[n.replace("left", "@").replace("right", "left").replace("@", "right")]
        for n in MODEL_JOINTS
    ],
    dtype=np.int64,
)


class BodySettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<name>.tracker.body]``.

    Attributes:
        iterations: Gauss-Newton iterations per frame.
        init_iterations: Iterations for a new person.
        huber_m: Residuals beyond this weigh less (Huber).
        max_residual_m: Points farther than this from every capsule surface are ignored.
        length_weight: Weight of a bone-length residual against one point's.
        prior_weight: Weight pulling each joint to its prediction (per axis).
        learn_frames: Frames over which a new person's bone lengths are measured from
            free fits (0: the template's, scaled to the person's height; measured better).
        min_support: Points near a joint's capsules for a confidence of 1.
        spine_mid_fraction: Where ``spine_mid`` sits up the torso (NITE torso, SDK v2
            SpineMid ~0.55; the SDK v1 "Spine" joint ~0.17).
        neck_fraction: Where ``neck`` sits from ``spine_shoulder`` to ``head``.
        foot_forward_m: The foot joint ahead of the ankle.
        foot_down_m: The foot joint below the ankle.
    """

    iterations: int = 6
    init_iterations: int = 25
    huber_m: float = 0.03
    max_residual_m: float = 0.15
    length_weight: float = 50.0
    prior_weight: float = 2.0
    learn_frames: int = 0
    min_support: float = 8.0
    spine_mid_fraction: float = 0.55
    neck_fraction: float = 0.35
    foot_forward_m: float = 0.06
    foot_down_m: float = 0.06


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
) -> float:  # pragma: no cover - compiled
    """Accumulate J^T W J and J^T W r of the point-to-surface residuals; returns the cost."""
    n = pts.shape[0]
    k = cap_a.shape[0]
    cost = 0.0
    for i in range(n):
        px, py, pz = pts[i, 0], pts[i, 1], pts[i, 2]
        best = 1e9
        bc = -1
        bt = 0.0
        bres = 0.0
        bnx = bny = bnz = 0.0
        for c in range(k):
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
        if bc < 0 or best > max_res:
            continue
        w = 1.0 if best <= huber else huber / best
        cost += w * bres * bres
        a, b = cap_a[bc], cap_b[bc]
        support[a] += 1.0 - bt
        support[b] += bt
        # d res / d x_a = -(1 - t) n, d res / d x_b = -t n.
        ja, jb = -(1.0 - bt), -bt
        nv = (bnx, bny, bnz)
        for p in range(3):
            g[3 * a + p] += w * ja * nv[p] * bres
            g[3 * b + p] += w * jb * nv[p] * bres
            for q in range(3):
                nn = w * nv[p] * nv[q]
                h[3 * a + p, 3 * a + q] += ja * ja * nn
                h[3 * b + p, 3 * b + q] += jb * jb * nn
                h[3 * a + p, 3 * b + q] += ja * jb * nn
                h[3 * b + p, 3 * a + q] += ja * jb * nn
    return cost


def tree_lengths(x: Array) -> Array:
    """Bone lengths (J,) of joint positions ``x`` (J, 3); 0 for the root."""
    lengths = np.zeros(len(MODEL_JOINTS))
    lengths[1:] = np.linalg.norm(x[1:] - x[PARENT[1:]], axis=1)
    return lengths


def enforce_lengths(x: Array, lengths: Array) -> Array:
    """Each child put back at its bone's length from its parent, root outwards."""
    out = x.copy()
    for j in range(1, len(MODEL_JOINTS)):
        p = PARENT[j]
        d = out[j] - out[p]
        n = float(np.linalg.norm(d))
        out[j] = out[p] + (d / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])) * lengths[j]
    return out


def template_pose(height_m: float, centre_xy: Array, forward_xy: Array) -> Array:
    """The standing template (J, 3): ``height_m`` tall, spine base over ``centre_xy``,
    facing ``forward_xy`` (left to its left)."""
    pose = standing_pose()
    scale = height_m / 1.74  # the template's head top (head joint + its capsule's radius)
    f = np.asarray(forward_xy, dtype=float)
    f = f / (np.linalg.norm(f) + 1e-12)
    rot = np.array([[f[0], -f[1], 0.0], [f[1], f[0], 0.0], [0.0, 0.0, 1.0]])
    base = np.array([centre_xy[0], centre_xy[1], 0.0])
    x = np.array([rot @ (pose[n] * scale) for n in MODEL_JOINTS])
    x[:, :2] += base[:2] - x[0, :2]
    return x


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
    x = x0.copy()
    pts = np.ascontiguousarray(points_m, dtype=float)
    cam = np.ascontiguousarray(camera_m, dtype=float)
    support = np.zeros(nj)
    cost = 0.0
    for _ in range(iterations):
        h = np.zeros((3 * nj, 3 * nj))
        g = np.zeros(3 * nj)
        support[:] = 0.0
        cost = _normal_equations(
            pts, x, _CAP_A, _CAP_B, _CAP_R, cam, s.max_residual_m, s.huber_m, h, g, support
        )
        if lengths is not None:
            for j in range(1, nj):
                p = PARENT[j]
                d = x[j] - x[p]
                n = float(np.linalg.norm(d)) + 1e-9
                u, r = d / n, n - lengths[j]
                w = s.length_weight
                jj, pp = slice(3 * j, 3 * j + 3), slice(3 * p, 3 * p + 3)
                uu = w * np.outer(u, u)
                h[jj, jj] += uu
                h[pp, pp] += uu
                h[jj, pp] -= uu
                h[pp, jj] -= uu
                g[jj] += w * u * r
                g[pp] -= w * u * r
        h[np.diag_indices_from(h)] += s.prior_weight
        g += s.prior_weight * (x - x0).ravel()
        x = x - np.linalg.solve(h, g).reshape(nj, 3)
        if lengths is not None:
            x = enforce_lengths(x, lengths)
    return BodyFit(x, support, cost / max(len(pts), 1))
