"""One tracked person's state between frames, and the joints the tracker reports.

:class:`PersonState` is what the tracker keeps per track (the body tree, its filters
and gesture detector, what it learnt of the limbs); :class:`PersonEstimate` is what
it reports per frame; :func:`output_joints` places the reported joints that are not
in the body tree (spine mid, neck, feet) from the tree.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from perception.skeleton.body_fit import BodyFit
from perception.skeleton.body_model import (
    LIMBS,
    MIRROR,
    MODEL_JOINTS,
    BodySettings,
    enforce_lengths,
    torso_frame,
    tree_lengths,
)
from perception.skeleton.gestures import GestureDetector
from perception.skeleton.joint_filter import JointFilter

__all__ = [
    "OUTPUT_JOINTS",
    "OUTPUT_MIRROR",
    "PersonEstimate",
    "PersonState",
    "explains_better",
    "lengths_of",
    "output_joints",
    "symmetric_lengths",
    "unexplained_cost",
]

Array = NDArray[np.float64]

#: Joints reported: the tree's, then those placed from it.
OUTPUT_JOINTS: tuple[str, ...] = (
    *MODEL_JOINTS,
    "spine_mid",
    "neck",
    "foot_left",
    "foot_right",
)
_J = {n: i for i, n in enumerate(MODEL_JOINTS)}
#: Each limb's joints as an index array (fancy indexing with a list converts it each time).
_LIMB_IX = {name: (idx, np.array(idx, dtype=np.int64)) for name, idx in LIMBS.items()}


def _mirror_name(name: str) -> str:
    return name.replace("left", "@").replace("right", "left").replace("@", "right")


#: Each output joint's index in the left-right mirrored order.
OUTPUT_MIRROR = np.array([OUTPUT_JOINTS.index(_mirror_name(n)) for n in OUTPUT_JOINTS])


@dataclass
class PersonState:
    """What the tracker keeps of one track between frames (base frame, m)."""

    filter: JointFilter
    gestures: GestureDetector
    x: Array
    lengths: Array | None = None
    samples: list[Array] = field(default_factory=list)
    frames: int = 0
    last_ns: int = 0
    support: Array = field(default_factory=lambda: np.zeros(len(MODEL_JOINTS)))
    #: Each limb's joints in the torso frame when last seen.
    limb_local: dict[str, Array] = field(default_factory=dict)
    #: Frames each limb has gone unseen.
    limb_unseen: dict[str, int] = field(default_factory=dict)
    #: The body's pelvis on the floor minus its blob's centroid (xy, m), last frame.
    blob_offset_m: Array | None = None
    #: The body was scaled to a whole blob (wholly in view, none of it hidden by the
    #: background; else to a cut one: rescaled when the whole body is seen).
    scaled_in_view: bool = False
    #: The body jumped to a new hypothesis (re-seed, re-fit) since the filters last
    #: saw it: by this much at each output joint (m).
    jump_m: Array | None = None

    def add_jump(self, jump_m: Array) -> None:
        """Add a jump of the body (m per output joint) for the filters to follow."""
        self.jump_m = jump_m if self.jump_m is None else self.jump_m + jump_m

    def reanchor(self, x0: Array, centroid_m: Array, reanchor_m: float) -> None:
        """Move the predicted body ``x0`` (in place, m) onto its blob (centroid, m) when
        the two part by more than ``reanchor_m`` on the floor.

        The fit only sees points within ``max_residual_m`` of the body, so a person who
        moved farther than that since the last processed frame (frames dropped under
        load, or a sudden start) would leave the body behind, fitted to nothing, while
        the blob tracker follows them.
        """
        if self.blob_offset_m is None:
            return
        want = centroid_m[:2] + self.blob_offset_m
        shift = want - x0[_J["spine_base"], :2]
        if float(np.linalg.norm(shift)) > reanchor_m:
            x0[:, :2] += shift

    def keep_limbs(
        self,
        x: Array,
        support: Array,
        lengths: Array,
        min_support: float,
        count_unseen: bool = True,
    ) -> Array:
        """Pose ``x`` (m) with each limb seen (``support`` points >= ``min_support``)
        kept in the torso frame, and each unseen one put back there (it turns with the
        body); bones set to ``lengths`` (m). ``count_unseen``: this is the frame's
        first pose (not a hypothesis of the same frame), so unseen limbs count a
        frame."""
        o, r = torso_frame(x)
        out = x.copy()
        sup = support.tolist()
        for name, (idx, ix) in _LIMB_IX.items():
            if sum(sup[i] for i in idx) >= min_support:
                self.limb_local[name] = (x[ix] - o) @ r
                self.limb_unseen[name] = 0
            else:
                if count_unseen:
                    self.limb_unseen[name] = self.limb_unseen.get(name, 0) + 1
                if name in self.limb_local:
                    out[ix] = o + self.limb_local[name] @ r.T
        return enforce_lengths(out, lengths)

    def face_walk(
        self, velocity_m_s: Array, turn_speed_m_s: float, turn_filter: bool = True
    ) -> None:
        """A person walking (``velocity_m_s``, base frame) faster than
        ``turn_speed_m_s`` faces where they walk: if the body's left and right say
        otherwise, swap them (and, if ``turn_filter``, the joint filters')."""
        v = velocity_m_s[:2]
        speed = float(np.linalg.norm(v))
        if speed < turn_speed_m_s:
            return
        x = self.x
        across = (x[_J["shoulder_left"]] - x[_J["shoulder_right"]]) + (
            x[_J["hip_left"]] - x[_J["hip_right"]]
        )
        forward = np.array([across[1], -across[0]])  # (left - right) x up, on the floor
        if float(np.dot(forward, v)) < -0.3 * speed * np.linalg.norm(forward):
            self.x = x[MIRROR]
            if turn_filter:
                self.filter.swap(OUTPUT_MIRROR)
            flip = np.array([1.0, -1.0, 1.0])
            self.limb_local = {_mirror_name(n): v * flip for n, v in self.limb_local.items()}


@dataclass(frozen=True)
class PersonEstimate:
    """One tracked person in one frame (base frame, ``OUTPUT_JOINTS`` order)."""

    track_id: int
    positions_m: Array
    velocities_m_s: Array
    covariances_m2: Array
    confidence: Array

    def joint(self, name: str) -> Array:
        """Position of joint ``name``."""
        p: Array = self.positions_m[OUTPUT_JOINTS.index(name)]
        return p


def output_joints(x: Array, b: BodySettings) -> Array:
    """The output joints (``OUTPUT_JOINTS``, m) of tree pose ``x`` (m)."""
    sb, ss, hd = x[_J["spine_base"]], x[_J["spine_shoulder"]], x[_J["head"]]
    across = x[_J["hip_left"]] - x[_J["hip_right"]]
    fwd = np.array([across[1], -across[0], 0.0])
    fwd /= np.linalg.norm(fwd) + 1e-12
    down = np.array([0.0, 0.0, b.foot_down_m])
    nj = len(x)
    out: Array = np.empty((nj + 4, 3))
    out[:nj] = x
    out[nj] = sb + b.spine_mid_fraction * (ss - sb)
    out[nj + 1] = ss + b.neck_fraction * (hd - ss)
    out[nj + 2] = x[_J["ankle_left"]] + b.foot_forward_m * fwd - down
    out[nj + 3] = x[_J["ankle_right"]] + b.foot_forward_m * fwd - down
    return out


def unexplained_cost(fit: BodyFit, pts: Array, b: BodySettings) -> float:
    """A fit's total robust cost, points it leaves unexplained (beyond
    ``max_residual_m``) counted at the Huber cost of that distance: a pose that
    explains fewer points is not better for it."""
    n = len(pts)
    outliers = max(n - float(fit.support.sum()), 0.0)
    return fit.cost * n + outliers * b.huber_m * b.max_residual_m


def explains_better(new: BodyFit, old: BodyFit, pts: Array, b: BodySettings) -> bool:
    """Whether hypothesis ``new`` lowers ``old``'s :func:`unexplained_cost` on ``pts``
    by at least ``reseed_gain`` (a hypothesis must clearly win to replace a pose)."""
    return unexplained_cost(new, pts, b) < (1.0 - b.reseed_gain) * unexplained_cost(old, pts, b)


def lengths_of(person: PersonState, x: Array) -> Array:
    """The person's bone lengths (m; while they are measured: those of ``x``)."""
    return person.lengths if person.lengths is not None else tree_lengths(x)


def symmetric_lengths(lengths: Array) -> Array:
    """Left and right bones averaged (people are nearly symmetric; halves the noise)."""
    out = lengths.copy()
    for i, n in enumerate(MODEL_JOINTS):
        if "left" in n:
            j = MODEL_JOINTS.index(n.replace("left", "right"))
            out[i] = out[j] = 0.5 * (lengths[i] + lengths[j])
    return out
