"""The body as a kinematic tree of capsules: its joints, bones and capsules, the
settings of its fit, the standing template a new person starts from, and the joint
limits of the neck and of the shoulder and pelvic girdles.

[HRI-3D]: "a human body can be modeled like some interconnected robots". The
tree is rooted at ``spine_base``; each of its 16 bones is a rigid link of a length
estimated per person, and 15 of them carry the capsules of ``kinematics.body``
(the shapes the simulator renders and the safety core measures). ``body_fit``
fits it to a person's points each frame; ``extremities`` re-poses its limbs on the
cloud's geodesic extremities.
"""

from __future__ import annotations

import functools
import math

import msgspec
import numpy as np
from numpy.typing import NDArray

from kinematics.body import BONES, standing_pose
from kinematics.jit import njit

__all__ = [
    "CAPSULES",
    "GIRDLE_BELOW",
    "GIRDLE_JOINTS",
    "GIRDLE_PARENTS",
    "KINECT_V1",
    "KINECT_V2",
    "LIMBS",
    "MIRROR",
    "MODEL_JOINTS",
    "PARENT",
    "BodySettings",
    "enforce_lengths",
    "enforce_lengths_inplace",
    "girdle_directions",
    "limit_girdle",
    "limit_girdle_inplace",
    "limit_head",
    "limit_head_inplace",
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
        reseed_every_frames: Every this many frames both arms are tried so as well
            (0: never; a ``seen`` arm can be caught in a wrong pose).
        reinit_every_frames: Every this many frames the body is also fitted afresh
            from the template (with the person's bone lengths, facing as the fit
            does) and that fit kept if it is ``reseed_gain`` better (0: never): the
            fit does not depend on the frame it started on: without it a limb
            caught in a wrong pose stays caught (docs/bench.md).
        max_girdle_deg: Joint limit of the shoulders and hips: each girdle bone
            (``spine_shoulder`` to a shoulder, ``spine_base`` to a hip) stays within
            this of the template's direction in the torso's frame (0: free).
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
    max_girdle_deg: float = 30.0
    reseed_every_frames: int = 10
    reinit_every_frames: int = 15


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


def tree_lengths(x: Array) -> Array:
    """Bone lengths (J,) of joint positions ``x`` (J, 3); 0 for the root."""
    lengths = np.zeros(len(MODEL_JOINTS))
    lengths[1:] = np.linalg.norm(x[1:] - x[PARENT[1:]], axis=1)
    return lengths


def enforce_lengths(x: Array, lengths: Array) -> Array:
    """Each child put back at its bone's length from its parent, root outwards."""
    out = np.array(x, dtype=float)
    enforce_lengths_inplace(out, np.asarray(lengths, dtype=float), PARENT)
    return out


@njit(cache=True)
def enforce_lengths_inplace(x: Array, lengths: Array, parent: IntArray) -> None:
    """:func:`enforce_lengths` on ``x`` itself (compiled: it runs every iteration)."""
    for j in range(1, x.shape[0]):
        p = parent[j]
        dx, dy, dz = x[j, 0] - x[p, 0], x[j, 1] - x[p, 1], x[j, 2] - x[p, 2]
        n = math.sqrt(dx * dx + dy * dy + dz * dz)
        if n > 1e-9:
            dx, dy, dz = dx / n, dy / n, dz / n
        else:
            dx, dy, dz = 0.0, 0.0, 1.0
        x[j, 0] = x[p, 0] + dx * lengths[j]
        x[j, 1] = x[p, 1] + dy * lengths[j]
        x[j, 2] = x[p, 2] + dz * lengths[j]


@njit(cache=True)
def _turn_into_cone(
    bone: Array, want: Array, fallback: Array, cos_lim: float, sin_lim: float
) -> Array:
    """``bone`` turned onto the cone of half-angle ``lim`` round the unit ``want`` if it
    lies outside (same length); else itself."""
    nb = math.sqrt(bone[0] ** 2 + bone[1] ** 2 + bone[2] ** 2)
    if nb < 1e-9:
        return bone
    cos = (bone[0] * want[0] + bone[1] * want[1] + bone[2] * want[2]) / nb
    if cos >= cos_lim:
        return bone
    side = bone / nb - cos * want
    ns = math.sqrt(side[0] ** 2 + side[1] ** 2 + side[2] ** 2)
    side = side / ns if ns > 1e-9 else fallback
    out: Array = nb * (cos_lim * want + sin_lim * side)
    return out


@njit(cache=True)
def limit_head_inplace(x: Array, cos_lim: float, sin_lim: float) -> None:
    """:func:`limit_head` on ``x`` itself, the limit as its cosine and sine."""
    axis = x[1] - x[0]  # spine_base -> spine_shoulder
    na = math.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
    if na < 1e-9:
        return
    x[2] = x[1] + _turn_into_cone(
        x[2] - x[1], axis / na, np.array([1.0, 0.0, 0.0]), cos_lim, sin_lim
    )


def limit_head(x: Array, max_bend_deg: float) -> Array:
    """The head bone turned back to within ``max_bend_deg`` of the torso's axis (the
    neck's joint limit; a free fit can fold the head down onto the chest)."""
    out = np.array(x, dtype=float)
    lim = math.radians(max_bend_deg)
    limit_head_inplace(out, math.cos(lim), math.sin(lim))
    return out


_GIRDLE = (
    (_J["shoulder_left"], _J["spine_shoulder"]),
    (_J["shoulder_right"], _J["spine_shoulder"]),
    (_J["hip_left"], _J["spine_base"]),
    (_J["hip_right"], _J["spine_base"]),
)


def _below(j: int) -> list[int]:
    """The joints below ``j`` in the tree."""
    out = []
    for k in range(len(MODEL_JOINTS)):
        a = int(PARENT[k])
        while a >= 0 and a != j:
            a = int(PARENT[a])
        if a == j:
            out.append(k)
    return out


#: The girdle joints, their parents, and the joints below each (padded with -1).
GIRDLE_JOINTS = np.array([j for j, _ in _GIRDLE], dtype=np.int64)
GIRDLE_PARENTS = np.array([p for _, p in _GIRDLE], dtype=np.int64)
GIRDLE_BELOW = np.full((4, 3), -1, dtype=np.int64)
for _i, (_j, _) in enumerate(_GIRDLE):
    GIRDLE_BELOW[_i, : len(_below(_j))] = _below(_j)


@functools.lru_cache(maxsize=8)
def girdle_directions(s: BodySettings) -> Array:
    """The template's girdle bones (shoulders from ``spine_shoulder``, hips from
    ``spine_base``) as unit vectors in the torso frame (forward, left, up), (4, 3).

    Cached per settings, read-only: every fit needs them, and building the template
    each time would be a sizeable share of a fit (docs/bench.md)."""
    x = template_pose(1.0, np.zeros(2), np.array([1.0, 0.0]), s)
    d = np.array([x[j] - x[p] for j, p in _GIRDLE])
    out: Array = d / np.linalg.norm(d, axis=1, keepdims=True)
    out.flags.writeable = False
    return out


@njit(cache=True)
def limit_girdle_inplace(
    x: Array,
    ref: Array,
    joints: IntArray,
    parents: IntArray,
    below: IntArray,
    cos_lim: float,
    sin_lim: float,
) -> None:
    """:func:`limit_girdle` on ``x`` itself (the girdle as ``GIRDLE_*``)."""
    u = x[1] - x[0]
    nu = math.sqrt(u[0] ** 2 + u[1] ** 2 + u[2] ** 2)
    if nu < 1e-9:
        return
    u = u / nu
    across = (x[joints[0]] - x[joints[1]]) + (x[joints[2]] - x[joints[3]])
    left = across - (across[0] * u[0] + across[1] * u[1] + across[2] * u[2]) * u
    nl = math.sqrt(left[0] ** 2 + left[1] ** 2 + left[2] ** 2)
    if nl < 1e-9:
        return
    left = left / nl
    fwd = np.array(
        [
            left[1] * u[2] - left[2] * u[1],
            left[2] * u[0] - left[0] * u[2],
            left[0] * u[1] - left[1] * u[0],
        ]
    )
    for i in range(joints.shape[0]):
        j, p = joints[i], parents[i]
        want = ref[i, 0] * fwd + ref[i, 1] * left + ref[i, 2] * u
        bone = x[j] - x[p]
        shift = x[p] + _turn_into_cone(bone, want, fwd, cos_lim, sin_lim) - x[j]
        x[j] += shift
        for k in below[i]:
            if k >= 0:
                x[k] += shift


def limit_girdle(x: Array, ref: Array, max_deg: float) -> Array:
    """The shoulders and hips turned back to within ``max_deg`` of the template's
    girdle directions ``ref`` (:func:`girdle_directions`) in the torso's frame (spine
    axis up), each with the limb below it: the shoulder and pelvic girdles barely move
    against the spine, while a free fit can fold a shoulder onto the chest."""
    out = np.array(x, dtype=float)
    lim = math.radians(max_deg)
    limit_girdle_inplace(
        out, ref, GIRDLE_JOINTS, GIRDLE_PARENTS, GIRDLE_BELOW, math.cos(lim), math.sin(lim)
    )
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
    n = math.hypot(float(across[0]), float(across[1])) + 1e-12
    lx, ly = float(across[0]) / n, float(across[1]) / n
    # Columns forward (= left x up), left, up; written out, as np.cross on 3-vectors
    # costs more than the rest of the function.
    rot = np.array([[ly, lx, 0.0], [-lx, ly, 0.0], [0.0, 0.0, 1.0]])
    return x[0].copy(), rot
