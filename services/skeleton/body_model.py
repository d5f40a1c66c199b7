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
camera, its arms re-posed (two-bone IK) to reach the blob's geodesic extremities
(as NITE found head, hands and feet: the points farthest from the torso along the
surface graph), so an arm held far from the template's is found from the first
frame. An arm unseen for a while (turned away, lost) is re-seeded the same way.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from kinematics.body import BONES
from sim.people import standing_pose

__all__ = [
    "CAPSULES",
    "KINECT_V1",
    "KINECT_V2",
    "LIMBS",
    "MIRROR",
    "MODEL_JOINTS",
    "PARENT",
    "BodyFit",
    "BodySettings",
    "fit_body",
    "geodesic_extremities",
    "place_arm",
    "reseed_arms",
    "template_pose",
    "torso_frame",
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
        base_height_fraction: The template's ``spine_base`` height, as a fraction of
            the head joint's. The SDKs place the pelvis joints differently: measured
            on the recordings in ../shared/data, Kinect v1 (MSRC-12, HipCenter)
            0.62-0.64, Kinect v2 (SpineBase) 0.48-0.51.
        hip_drop_fraction: The hips below ``spine_base`` (same unit): v1 0.040-0.048,
            v2 0.0.
        hip_half_width_fraction: Each hip out from ``spine_base`` (same unit): v1 and
            v2 0.045-0.05.
        knee_height_fraction: The knees' height (same unit): v1 0.26-0.32, v2 0.27-0.29.
        max_head_bend_deg: Joint limit of the neck: the head bone (``spine_shoulder`` to
            ``head``) turns at most this far from the torso's axis.
        reseed_after_frames: An arm unseen this many frames is re-seeded on the
            cloud's geodesic extremities (kept if the fit is better for it); a new
            person's arms are seeded so from the start.
        reseed_gain: A re-seeded fit is kept only if it lowers the robust cost (points
            left unexplained included) by this fraction.
        limb_min_support: A limb (arm below the shoulder, leg below the hip) with
            fewer points than this is unseen: it keeps its last seen pose relative to
            the torso (it turns with the body instead of staying behind).
        reanchor_m: A body predicted this far (on the floor) from where its blob puts
            it is moved onto the blob before the fit (it would not see its points).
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
    base_height_fraction: float = 0.95 / 1.64
    hip_drop_fraction: float = 0.03 / 1.64
    hip_half_width_fraction: float = 0.10 / 1.64
    knee_height_fraction: float = 0.50 / 1.64
    max_head_bend_deg: float = 50.0
    reseed_after_frames: int = 10
    reseed_gain: float = 0.05
    reanchor_m: float = 0.1
    limb_min_support: float = 16.0


#: Kinect v1 (SDK 1.x) joint definitions, from the MSRC-12 recordings.
KINECT_V1 = BodySettings(
    spine_mid_fraction=0.17,
    base_height_fraction=0.63,
    hip_drop_fraction=0.045,
    hip_half_width_fraction=0.046,
    knee_height_fraction=0.28,
)
#: Kinect v2 (SDK 2.0) joint definitions, from the Labanotation recordings.
KINECT_V2 = BodySettings(
    spine_mid_fraction=0.55,
    base_height_fraction=0.50,
    hip_drop_fraction=0.0,
    hip_half_width_fraction=0.048,
    knee_height_fraction=0.285,
)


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


def limit_head(x: Array, max_bend_deg: float) -> Array:
    """The head bone turned back to within ``max_bend_deg`` of the torso's axis (the
    neck's joint limit; a free fit can fold the head down onto the chest)."""
    sb, ss, hd = x[_J["spine_base"]], x[_J["spine_shoulder"]], x[_J["head"]]
    axis, bone = ss - sb, hd - ss
    na, nb = float(np.linalg.norm(axis)), float(np.linalg.norm(bone))
    if na < 1e-9 or nb < 1e-9:
        return x
    a = axis / na
    cos = float(np.dot(bone, a)) / nb
    lim = math.radians(max_bend_deg)
    if cos >= math.cos(lim):
        return x
    side = bone / nb - cos * a
    ns = float(np.linalg.norm(side))
    side = side / ns if ns > 1e-9 else np.array([1.0, 0.0, 0.0])
    out = x.copy()
    out[_J["head"]] = ss + nb * (math.cos(lim) * a + math.sin(lim) * side)
    return out


def template_pose(
    height_m: float, centre_xy: Array, forward_xy: Array, s: BodySettings | None = None
) -> Array:
    """The standing template (J, 3): ``height_m`` tall, spine base over ``centre_xy``,
    facing ``forward_xy`` (left to its left), its pelvis and knees placed as ``s`` says
    (the SDK's joint definitions)."""
    s = s or BodySettings()
    pose = standing_pose()
    head = float(pose["head"][2])
    base = s.base_height_fraction * head
    hip = base - s.hip_drop_fraction * head
    knee = s.knee_height_fraction * head
    pose["spine_base"] = np.array([0.0, 0.0, base])
    for side, sign in (("left", 1.0), ("right", -1.0)):
        y = sign * s.hip_half_width_fraction * head
        pose[f"hip_{side}"] = np.array([0.0, y, hip])
        pose[f"knee_{side}"] = np.array([0.0, y, knee])
        pose[f"ankle_{side}"] = np.array([0.0, y, float(pose[f"ankle_{side}"][2])])
    scale = height_m / 1.74  # the template's head top (head joint + its capsule's radius)
    f = np.asarray(forward_xy, dtype=float)
    f = f / (np.linalg.norm(f) + 1e-12)
    rot = np.array([[f[0], -f[1], 0.0], [f[1], f[0], 0.0], [0.0, 0.0, 1.0]])
    x = np.array([rot @ (pose[n] * scale) for n in MODEL_JOINTS])
    x[:, :2] += np.asarray(centre_xy, dtype=float)[:2] - x[0, :2]
    return x


#: The limbs (joints below the torso) that can go unseen, and be re-seeded.
LIMBS: dict[str, tuple[int, ...]] = {
    "arm_left": (_J["elbow_left"], _J["wrist_left"], _J["hand_left"]),
    "arm_right": (_J["elbow_right"], _J["wrist_right"], _J["hand_right"]),
    "leg_left": (_J["knee_left"], _J["ankle_left"]),
    "leg_right": (_J["knee_right"], _J["ankle_right"]),
}


def torso_frame(x: Array) -> tuple[Array, Array]:
    """The torso's frame at pose ``x``: origin ``spine_base`` and rotation (columns
    forward, left, up; up is the base frame's z)."""
    across = (x[_J["shoulder_left"]] - x[_J["shoulder_right"]]) + (
        x[_J["hip_left"]] - x[_J["hip_right"]]
    )
    left = np.array([across[0], across[1], 0.0])
    left /= np.linalg.norm(left) + 1e-12
    up = np.array([0.0, 0.0, 1.0])
    return x[0].copy(), np.stack([np.cross(left, up), left, up], axis=1)


def geodesic_extremities(
    points_m: Array, start_m: Array, edge_m: float = 0.09, count: int = 8, spread_m: float = 0.3
) -> Array:
    """The cloud's extremities by geodesic distance from ``start_m`` (the torso), as
    NITE found head, hands and feet: the point farthest along the surface graph (edges
    between points within ``edge_m``), then the farthest of those more than
    ``spread_m`` (geodesic) from every one found, up to ``count``. Returns (E, 3),
    farthest first."""
    n = len(points_m)
    if n < 2:
        return np.zeros((0, 3))
    tree = cKDTree(points_m)
    pairs = tree.query_pairs(edge_m, output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 3))
    w = np.linalg.norm(points_m[pairs[:, 0]] - points_m[pairs[:, 1]], axis=1) + 1e-6
    graph = coo_matrix((w, (pairs[:, 0], pairs[:, 1])), shape=(n, n)).tocsr()
    src = int(tree.query(start_m)[1])
    reach = dijkstra(graph, directed=False, indices=src)
    reach[~np.isfinite(reach)] = -1.0
    out = []
    for _ in range(count):
        i = int(np.argmax(reach))
        if reach[i] < spread_m:
            break
        out.append(points_m[i])
        near = dijkstra(graph, directed=False, indices=i, limit=spread_m)
        reach[np.isfinite(near)] = -1.0
    return np.array(out).reshape(-1, 3)


def place_arm(x: Array, side: str, target_m: Array, lengths: Array) -> Array:
    """The arm on ``side`` re-posed (two-bone IK) to put its hand at ``target_m``, the
    elbow bending down: how an extremity re-seeds a limb."""
    sh, el, wr, hd = (_J[f"{n}_{side}"] for n in ("shoulder", "elbow", "wrist", "hand"))
    l1, l2 = lengths[el], lengths[wr] + lengths[hd]
    s0 = x[sh]
    d_vec = target_m - s0
    d = min(float(np.linalg.norm(d_vec)), 0.999 * (l1 + l2))
    if d < 1e-6:
        return x
    u = d_vec / np.linalg.norm(d_vec)
    cos_a = np.clip((l1 * l1 + d * d - l2 * l2) / (2 * l1 * d), -1.0, 1.0)
    pole = np.array([0.0, 0.0, -1.0]) - u * (-u[2])
    if np.linalg.norm(pole) < 1e-6:
        pole = np.cross(u, np.array([0.0, 1.0, 0.0]))
    pole /= np.linalg.norm(pole)
    out = x.copy()
    out[el] = s0 + l1 * (cos_a * u + math.sqrt(1.0 - cos_a * cos_a) * pole)
    f = s0 + d * u - out[el]
    f /= np.linalg.norm(f) + 1e-12
    out[wr] = out[el] + lengths[wr] * f
    out[hd] = out[wr] + lengths[hd] * f
    return out


def reseed_arms(
    x: Array, points_m: Array, lengths: Array, sides: tuple[str, ...] = ("left", "right")
) -> Array:
    """Each arm on ``sides`` re-posed to reach the farthest (geodesic) extremity that
    it can reach (half to 1.1 arm lengths away), nearer its own shoulder than the
    other, not the head nor below the knees; left alone if its hand is there already."""
    ext = geodesic_extremities(points_m, x[0])
    if len(ext) == 0:
        return x
    out = x.copy()
    head, knee = x[_J["head"]], 0.5 * (x[_J["knee_left"]] + x[_J["knee_right"]])
    used: list[int] = []
    for side in sides:
        sh, hd = _J[f"shoulder_{side}"], _J[f"hand_{side}"]
        other = _J[f"shoulder_{'right' if side == 'left' else 'left'}"]
        reach = lengths[_J[f"elbow_{side}"]] + lengths[_J[f"wrist_{side}"]] + lengths[hd]
        best = -1
        for k, e in enumerate(ext):
            d = float(np.linalg.norm(e - out[sh]))
            if (
                k in used
                or not 0.5 * reach <= d <= 1.1 * reach
                or e[2] < knee[2]
                or np.linalg.norm(e - head) < 0.15
                or np.linalg.norm(e - out[other]) < d  # nearer the other shoulder
            ):
                continue
            best = k
            break
        if best >= 0 and np.linalg.norm(ext[best] - out[hd]) > 0.08:
            used.append(best)
            out = place_arm(out, side, ext[best], lengths)
    return out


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
        x = limit_head(x, s.max_head_bend_deg)
    return BodyFit(x, support, cost / max(len(pts), 1))
