"""The skeleton tracker core: depth frame + robot joint state -> tracked skeletons and
gesture events, in the robot base frame. Pure: time comes from the stamps.

Stages per frame (timed in :attr:`SkeletonFrame.stage_s`): background change
detection, foreground cloud without the robot, voxel + DBSCAN blobs and tracks,
the body fit per person, per-joint filters, gestures.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import msgspec
import numpy as np
from numpy.typing import NDArray

from safety.arm_geometry import ArmGeometry
from services.skeleton.background import BackgroundModel, BackgroundSettings
from services.skeleton.body_fit import BodyFit, fit_body
from services.skeleton.body_model import (
    LIMBS,
    MIRROR,
    MODEL_JOINTS,
    BodySettings,
    enforce_lengths,
    template_pose,
    torso_frame,
    tree_lengths,
)
from services.skeleton.extremities import reseed_arms
from services.skeleton.foreground import foreground_points
from services.skeleton.gestures import GestureDetector, GestureEventData, GestureSettings
from services.skeleton.joint_filter import JointFilter, JointFilterSettings
from services.skeleton.people import BlobTrack, BlobTracker, PeopleSettings, find_blobs
from sim.pinhole import Intrinsics

__all__ = [
    "OUTPUT_JOINTS",
    "PersonEstimate",
    "SkeletonCore",
    "SkeletonFrame",
    "TrackerSettings",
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
_OUT_MIRROR = np.array(
    [
        OUTPUT_JOINTS.index(n.replace("left", "@").replace("right", "left").replace("@", "right"))
        for n in OUTPUT_JOINTS
    ],
    dtype=np.int64,
)
STAGES = ("background", "foreground", "people", "body", "filter", "gestures")


class TrackerSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The tracker (``[services.<name>.tracker]``).

    Attributes:
        stride: Take every ``stride``-th pixel of each row and column.
        robot_margin_m: Foreground within the arm's capsules grown by this is the robot.
        turn_speed_m_s: Walking faster than this, a person faces where they walk.
        background: Background model.
        people: Clustering and tracks.
        body: Body model fit.
        filter: Per-joint filters.
        gestures: Take/place detection.
    """

    stride: int = 2
    robot_margin_m: float = 0.08
    turn_speed_m_s: float = 0.4
    background: BackgroundSettings = BackgroundSettings()
    people: PeopleSettings = PeopleSettings()
    body: BodySettings = BodySettings()
    filter: JointFilterSettings = JointFilterSettings()
    gestures: GestureSettings = GestureSettings()


@dataclass
class _Person:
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
    #: The body was scaled to a blob wholly in view (else to a cut one: rescaled when
    #: the whole body comes into view).
    scaled_in_view: bool = False
    #: This frame's fit jumped to a new hypothesis (re-seed, re-fit): by this much at
    #: each output joint.
    jump_m: Array | None = None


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


@dataclass
class SkeletonFrame:
    """The result of one depth frame."""

    stamp_ns: int
    people: list[PersonEstimate]
    events: list[GestureEventData]
    stage_s: dict[str, float]
    foreground_px: int = 0
    robot_px: int = 0
    blobs_rejected: int = 0


class SkeletonCore:
    """The tracker for one depth camera.

    Args:
        k: Depth intrinsics.
        base_T_depth: The depth camera's pose in the robot base frame (calibration).
        settings: Tracker settings.
        arm: The robot's capsule geometry (None: no robot in view).
    """

    def __init__(
        self,
        k: Intrinsics,
        base_T_depth: Array,
        settings: TrackerSettings | None = None,
        arm: ArmGeometry | None = None,
    ) -> None:
        self.k = k
        self.base_T_depth = np.asarray(base_T_depth, dtype=float)
        self.camera_m = self.base_T_depth[:3, 3].copy()
        self.depth_T_base = np.linalg.inv(self.base_T_depth)
        self.s = settings or TrackerSettings()
        self.arm = arm
        self.q: Array | None = None
        self.background = BackgroundModel((k.height, k.width), self.s.background)
        self.tracker = BlobTracker(self.s.people)
        self.frames = 0

    def joint_state(self, stamp_ns: int, q_rad: Array) -> None:
        """The robot's latest joint angles (its capsules are taken out of the foreground)."""
        if self.arm is not None and len(q_rad) != self.arm.dof:
            raise ValueError(f"joint state has {len(q_rad)} joints, the robot {self.arm.dof}")
        self.q = np.asarray(q_rad, dtype=float)

    def _robot(self) -> tuple[Array | None, Array | None, Array | None]:
        if self.arm is None or self.q is None:
            return None, None, None
        placed = self.arm.place(self.q)
        return placed.p0, placed.p1, placed.radius

    def step(self, stamp_ns: int, depth_m: Array) -> SkeletonFrame:
        """Track the people in one depth frame (metres, 0 or NaN = no data)."""
        t = [time.perf_counter()]
        times: dict[str, float] = dict.fromkeys(STAGES, 0.0)
        self.frames += 1
        if not self.background.ready:
            self.background.learn(depth_m)
            times["background"] = time.perf_counter() - t[0]
            return SkeletonFrame(stamp_ns, [], [], times)
        fg = self.background.foreground(depth_m)
        t.append(time.perf_counter())
        p0, p1, rad = self._robot()
        cloud = foreground_points(
            depth_m,
            fg,
            self.k,
            self.base_T_depth,
            p0,
            p1,
            rad,
            self.s.robot_margin_m,
            self.s.stride,
        )
        t.append(time.perf_counter())
        blobs, rejected = find_blobs(cloud.points_m, self.s.people, self.depth_T_base, self.k)
        tracks = self.tracker.step(blobs, stamp_ns)
        t.append(time.perf_counter())
        fits = [(tr, self._fit(tr, stamp_ns)) for tr in tracks]
        t.append(time.perf_counter())
        people, events = [], []
        for tr, person in fits:
            people.append(self._filter(tr.track_id, person, stamp_ns))
        t.append(time.perf_counter())
        for est, (_, person) in zip(people, fits, strict=True):
            joints = {n: est.positions_m[i] for i, n in enumerate(OUTPUT_JOINTS)}
            conf = {n: float(est.confidence[i]) for i, n in enumerate(OUTPUT_JOINTS)}
            events += person.gestures.step(stamp_ns, est.track_id, joints, conf)
        t.append(time.perf_counter())
        # The background learns only while nobody is tracked.
        self.background.update(depth_m, self._protect(fg))
        for i, name in enumerate(STAGES):
            times[name] = t[i + 1] - t[i]
        times["background"] += time.perf_counter() - t[-1]
        return SkeletonFrame(
            stamp_ns, people, events, times, int(fg.sum()), cloud.robot_pixels, rejected
        )

    def _protect(self, fg: NDArray[np.bool_]) -> NDArray[np.bool_]:
        # While anyone is tracked the nearer foreground is theirs: it never becomes
        # background (cheap and safe); with nobody in view, foreground that holds
        # still for fill_frames does.
        return fg if self.tracker.tracks else np.zeros_like(fg)

    # --- per person ----------------------------------------------------------------
    def _fit(self, tr: BlobTrack, stamp_ns: int) -> _Person:
        assert tr.blob is not None
        b, pts = self.s.body, tr.blob.points_m
        person = tr.state if isinstance(tr.state, _Person) else None
        if person is None:
            to_cam = self.camera_m[:2] - tr.blob.centroid_m[:2]
            fit, lengths0 = self._initial_fit(pts, tr.blob.centroid_m, to_cam)  # facing it
            person = _Person(
                JointFilter(len(OUTPUT_JOINTS), self.s.filter),
                GestureDetector(self.s.gestures),
                fit.x,
                lengths=None if b.learn_frames > 0 else lengths0,
                scaled_in_view=tr.blob.in_view,
            )
            tr.state = person
        elif not person.scaled_in_view and tr.blob.in_view:
            # Started on a body cut by the image (walking in from its side, the first
            # columns seen are a shoulder's): now that all of it is seen, scale the body
            # to it afresh.
            forward = torso_frame(person.x)[1][:2, 0]
            fit, lengths0 = self._initial_fit(pts, tr.blob.centroid_m, forward)
            person.jump_m = self._outputs(fit.x) - self._outputs(person.x)
            person.lengths = None if b.learn_frames > 0 else lengths0
            person.samples.clear()
            person.limb_local.clear()
            person.scaled_in_view = True
        else:
            x0 = person.x.copy()
            dt = (stamp_ns - person.last_ns) / 1e9
            if person.filter.bank.stamp_ns is not None and 0 < dt < 0.5:
                seen = person.support >= self.s.filter.min_support
                x0[seen] += person.filter.velocities[: len(MODEL_JOINTS)][seen] * dt
            self._reanchor(person, x0, tr.blob.centroid_m)
            lengths = person.lengths
            if lengths is None:
                lengths = (
                    np.median(np.array(person.samples), axis=0)
                    if person.samples
                    else tree_lengths(x0)
                )
            fit = fit_body(pts, x0, lengths, self.camera_m, b, b.iterations)
            tracked = fit.x
            # Every arm now and then, and an arm unseen a while, is re-seeded on the
            # extremities; now and then the whole body is fitted afresh from the
            # template (a limb caught in a wrong pose that explains its points about as
            # well is not otherwise let go). People (track ids) take turns.
            turn = person.frames + 7 * tr.track_id
            periodic = b.reseed_every_frames > 0 and turn % b.reseed_every_frames == 0
            arms = tuple(
                side
                for side in ("left", "right")
                if periodic or person.limb_unseen.get(f"arm_{side}", 0) >= b.reseed_after_frames
            )
            if arms and b.iterations > 0:
                seeded = reseed_arms(fit.x, pts, lengths, arms)
                if not np.array_equal(seeded, fit.x):
                    again = fit_body(pts, seeded, lengths, self.camera_m, b, b.iterations)
                    if _worse(again, pts, b) < (1.0 - b.reseed_gain) * _worse(fit, pts, b):
                        fit = again
                for side in arms:
                    person.limb_unseen[f"arm_{side}"] = 0
            if b.reinit_every_frames > 0 and (turn + 3) % b.reinit_every_frames == 0:
                forward = torso_frame(fit.x)[1][:2, 0]
                fresh, _ = self._initial_fit(pts, tr.blob.centroid_m, forward, lengths)
                if _worse(fresh, pts, b) < (1.0 - b.reseed_gain) * _worse(fit, pts, b):
                    fit = fresh
                    person.limb_local.clear()
            if fit.x is not tracked:
                # A new hypothesis, not motion: the joint filters jump with the body.
                person.jump_m = self._outputs(fit.x) - self._outputs(tracked)
        free = fit_body(pts, fit.x, None, self.camera_m, b, 1) if person.lengths is None else None
        if free is not None:
            person.samples.append(_symmetric(tree_lengths(free.x)))
            if len(person.samples) >= b.learn_frames:
                person.lengths = np.median(np.array(person.samples), axis=0)
                fit.x = enforce_lengths(fit.x, person.lengths)
        person.x = self._limbs(person, fit.x, fit.support, lengths_of(person, fit.x))
        person.blob_offset_m = person.x[_J["spine_base"], :2] - tr.blob.centroid_m[:2]
        person.support = fit.support
        person.frames += 1
        person.last_ns = stamp_ns
        self._face_walk(tr, person)
        return person

    def _initial_fit(
        self, pts: Array, centroid_m: Array, facing_xy: Array, lengths: Array | None = None
    ) -> tuple[BodyFit, Array]:
        """A body fitted from the standing template: as tall as the blob, facing
        ``facing_xy``, its pelvis 0.1 m behind the blob's centroid as the camera sees it
        (the centroid of a body's visible surface), its limbs seeded on the geodesic
        extremities if that explains the cloud better; with the template's bone lengths
        (scaled to the blob) unless ``lengths`` are given."""
        b = self.s.body
        to_cam = self.camera_m[:2] - centroid_m[:2]
        back = 0.1 * to_cam / (np.linalg.norm(to_cam) + 1e-12)
        x0 = template_pose(float(pts[:, 2].max()), centroid_m[:2] - back, facing_xy, b)
        if lengths is None:
            lengths = tree_lengths(x0)
        else:
            x0 = enforce_lengths(x0, lengths)
        fit = fit_body(pts, x0, lengths, self.camera_m, b, b.init_iterations)
        seeded = reseed_arms(x0, pts, lengths) if b.init_iterations > 0 else x0
        if not np.array_equal(seeded, x0):
            again = fit_body(pts, seeded, lengths, self.camera_m, b, b.init_iterations)
            if _worse(again, pts, b) < (1.0 - b.reseed_gain) * _worse(fit, pts, b):
                fit = again
        return fit, lengths

    def _reanchor(self, person: _Person, x0: Array, centroid_m: Array) -> None:
        """Move the predicted body (in place) onto its blob when the two part by more
        than ``reanchor_m`` on the floor.

        The fit only sees points within ``max_residual_m`` of the body, so a person who
        moved farther than that since the last processed frame (frames dropped under
        load, or a sudden start) would leave the body behind, fitted to nothing, while
        the blob tracker follows them.
        """
        if person.blob_offset_m is None:
            return
        want = centroid_m[:2] + person.blob_offset_m
        shift = want - x0[_J["spine_base"], :2]
        if float(np.linalg.norm(shift)) > self.s.body.reanchor_m:
            x0[:, :2] += shift

    def _limbs(self, person: _Person, x: Array, support: Array, lengths: Array) -> Array:
        """A seen limb's pose is kept in the torso frame; an unseen one is put back
        there (it turns with the body)."""
        o, r = torso_frame(x)
        out = x.copy()
        for name, idx in LIMBS.items():
            ix = list(idx)
            if support[ix].sum() >= self.s.body.limb_min_support:
                person.limb_local[name] = (x[ix] - o) @ r
                person.limb_unseen[name] = 0
            else:
                person.limb_unseen[name] = person.limb_unseen.get(name, 0) + 1
                if name in person.limb_local:
                    out[ix] = o + person.limb_local[name] @ r.T
        return enforce_lengths(out, lengths)

    def _face_walk(self, tr: BlobTrack, person: _Person) -> None:
        """A person walking faster than ``turn_speed_m_s`` faces where they walk: if the
        fit's left and right say otherwise, swap them."""
        v = tr.velocity_m_s[:2]
        speed = float(np.linalg.norm(v))
        if speed < self.s.turn_speed_m_s:
            return
        x = person.x
        across = (x[_J["shoulder_left"]] - x[_J["shoulder_right"]]) + (
            x[_J["hip_left"]] - x[_J["hip_right"]]
        )
        forward = np.array([across[1], -across[0]])  # (left - right) x up, on the floor
        if float(np.dot(forward, v)) < -0.3 * speed * np.linalg.norm(forward):
            person.x = x[MIRROR]
            person.filter.swap(_OUT_MIRROR)
            flip = np.array([1.0, -1.0, 1.0])
            person.limb_local = {
                n.replace("left", "@").replace("right", "left").replace("@", "right"): v * flip
                for n, v in person.limb_local.items()
            }

    def _outputs(self, x: Array) -> Array:
        """The output joints (``OUTPUT_JOINTS``) of tree pose ``x``."""
        b = self.s.body
        sb, ss, hd = x[_J["spine_base"]], x[_J["spine_shoulder"]], x[_J["head"]]
        across = x[_J["hip_left"]] - x[_J["hip_right"]]
        fwd = np.array([across[1], -across[0], 0.0])
        fwd /= np.linalg.norm(fwd) + 1e-12
        down = np.array([0.0, 0.0, b.foot_down_m])
        extra = np.array(
            [
                sb + b.spine_mid_fraction * (ss - sb),
                ss + b.neck_fraction * (hd - ss),
                x[_J["ankle_left"]] + b.foot_forward_m * fwd - down,
                x[_J["ankle_right"]] + b.foot_forward_m * fwd - down,
            ]
        )
        out: Array = np.vstack([x, extra])
        return out

    def _filter(self, track_id: int, person: _Person, stamp_ns: int) -> PersonEstimate:
        z = self._outputs(person.x)
        if person.jump_m is not None:
            person.filter.shift(person.jump_m)
            person.jump_m = None
        sup = person.support
        support = np.concatenate(
            [sup, [min(sup[0], sup[1]), min(sup[1], sup[2]), sup[13], sup[16]]]
        )
        person.filter.update(stamp_ns, z, support, self.base_T_depth, self.k)
        f = person.filter
        return PersonEstimate(
            track_id=track_id,
            positions_m=f.positions.copy(),
            velocities_m_s=f.velocities.copy(),
            covariances_m2=f.covariances.copy(),
            confidence=f.confidence(),
        )


def _worse(fit: BodyFit, pts: Array, b: BodySettings) -> float:
    """A fit's total robust cost, points it leaves unexplained (beyond
    ``max_residual_m``) counted at the Huber cost of that distance: a pose that
    explains fewer points is not better for it."""
    n = len(pts)
    outliers = max(n - float(fit.support.sum()), 0.0)
    return fit.cost * n + outliers * b.huber_m * b.max_residual_m


def lengths_of(person: _Person, x: Array) -> Array:
    """The person's bone lengths (while they are measured: those of ``x``)."""
    return person.lengths if person.lengths is not None else tree_lengths(x)


def _symmetric(lengths: Array) -> Array:
    """Left and right bones averaged (people are nearly symmetric; halves the noise)."""
    out = lengths.copy()
    for i, n in enumerate(MODEL_JOINTS):
        if "left" in n:
            j = MODEL_JOINTS.index(n.replace("left", "right"))
            out[i] = out[j] = 0.5 * (lengths[i] + lengths[j])
    return out
