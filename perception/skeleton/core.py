"""The skeleton tracker core: depth frame + robot joint state -> tracked skeletons and
gesture events, in the robot base frame. Pure: time comes from the stamps.

Stages per frame (timed in :attr:`SkeletonFrame.stage_s`): background change
detection, foreground cloud without the robot, voxel + DBSCAN blobs and tracks,
the body fit per person, per-joint filters, gestures.

Gestures and the background's update need nothing the frame's skeletons need, so a
caller that publishes the skeletons first can leave them for after:
``step(..., defer_finish=True)`` returns the frame without its gesture events, and
:meth:`SkeletonCore.finish` then runs the two and returns them (``step`` runs an
unfinished frame's first, so nothing is lost if ``finish`` is never called).

The fit tracks each body from its last pose. Now and then other hypotheses are
tried on the same points (arms re-seeded on the cloud's extremities, the body
fitted afresh from the template) and kept if they explain the points better. They
cost several fits, so they are not tried before the frame's skeletons go out:
:meth:`SkeletonCore.refine` tries them after (the node calls it once it has
published), and a winner becomes the start of the next frame. A caller that never
calls ``refine`` gets the same results: ``step`` runs what is pending first.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from kinematics.arm_geometry import ArmGeometry
from perception.skeleton.background import BackgroundFrame, BackgroundModel
from perception.skeleton.body_fit import BodyFit, fit_body
from perception.skeleton.body_model import (
    MODEL_JOINTS,
    enforce_lengths,
    torso_frame,
    tree_lengths,
)
from perception.skeleton.foreground import foreground_points
from perception.skeleton.gestures import GestureDetector, GestureEventData
from perception.skeleton.hypotheses import Hypotheses, Outcome, initial_fit, try_hypotheses
from perception.skeleton.joint_filter import JointFilter
from perception.skeleton.people import BlobTrack, BlobTracker, find_blobs
from perception.skeleton.person import (
    OUTPUT_JOINTS,
    PersonEstimate,
    PersonState,
    lengths_of,
    output_joints,
    symmetric_lengths,
)
from perception.skeleton.settings import TrackerSettings
from sensors.pinhole import Intrinsics

__all__ = [
    "OUTPUT_JOINTS",
    "PersonEstimate",
    "SkeletonCore",
    "SkeletonFrame",
    "TrackerSettings",
]

Array = NDArray[np.float64]

_J = {n: i for i, n in enumerate(MODEL_JOINTS)}
#: Timed stages of a frame; ``refine`` is the hypotheses of the frame before when
#: ``step`` had to run them (the caller had not called :meth:`SkeletonCore.refine`);
#: ``finish`` the gestures and background update of the frame before, likewise.
#: ``background`` is the change detection, plus the update when not deferred.
STAGES = (
    "refine",
    "finish",
    "background",
    "foreground",
    "people",
    "body",
    "filter",
    "gestures",
)


@dataclass(frozen=True)
class _Unfinished:
    """What :meth:`SkeletonCore.finish` is to do for a frame: its gestures and the
    background's update."""

    stamp_ns: int
    #: The depth on the stride grid, metres, and where it was foreground.
    grid_m: Array
    foreground: NDArray[np.bool_]
    #: Each person's filtered estimate with its state (whose gesture detector runs).
    people: tuple[tuple[PersonEstimate, PersonState], ...]


@dataclass
class SkeletonFrame:
    """The result of one depth frame (``foreground_px``, ``robot_px``: pixels of the
    stride grid that were foreground, and of those the robot's)."""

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
        self.background = BackgroundModel((k.height, k.width), self.s.background, self.s.stride)
        self.tracker = BlobTracker(self.s.people)
        self.frames = 0
        self._pending: list[Hypotheses] = []
        self._unfinished: _Unfinished | None = None
        #: Hypotheses tried and kept, over the run.
        self.hypotheses_tried = 0
        self.hypotheses_kept = 0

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

    def step(
        self,
        stamp_ns: int,
        depth_m: NDArray[Any],
        scale_m: float = 1.0,
        *,
        defer_finish: bool = False,
    ) -> SkeletonFrame:
        """Track the people in one depth frame (0 or NaN = no data).

        Args:
            stamp_ns: The frame's stamp.
            depth_m: The depth image (H, W), metres times ``1 / scale_m``.
            scale_m: Metres per unit of ``depth_m`` (0.001 for a 16UC1 image in mm).
            defer_finish: Leave the frame's gestures and background update to
                :meth:`finish` (the frame's ``events`` are then those of an earlier
                frame left unfinished, if any).
        """
        times: dict[str, float] = dict.fromkeys(STAGES, 0.0)
        carried: list[GestureEventData] = []
        if self._unfinished is not None:
            t_finish = time.perf_counter()
            carried = self.finish()
            times["finish"] = time.perf_counter() - t_finish
        if self._pending:
            times["refine"] = self.refine()
        t = [time.perf_counter()]
        self.frames += 1
        # Only the stride grid is read: convert (and copy) that alone.
        s = self.s.stride
        grid: Array = np.multiply(depth_m[::s, ::s], scale_m, dtype=float)
        if not self.background.ready:
            self.background.learn(grid)
            times["background"] = time.perf_counter() - t[0]
            return SkeletonFrame(stamp_ns, [], carried, times)
        fg = self.background.foreground(grid)
        t.append(time.perf_counter())
        p0, p1, rad = self._robot()
        cloud = foreground_points(
            grid,
            fg,
            self.k,
            self.base_T_depth,
            p0,
            p1,
            rad,
            self.s.robot_margin_m,
            self.s.stride,
            depth_on_grid=True,
        )
        t.append(time.perf_counter())
        seen = BackgroundFrame(
            grid, fg, self.s.background, self.s.stride, self.k, self.base_T_depth
        )
        blobs, rejected = find_blobs(cloud.points_m, self.s.people, self.depth_T_base, self.k, seen)
        tracks = self.tracker.step(blobs, stamp_ns)
        t.append(time.perf_counter())
        fits = [(tr, self._fit(tr, stamp_ns)) for tr in tracks]
        t.append(time.perf_counter())
        people = [self._filter(tr.track_id, person, stamp_ns) for tr, person in fits]
        t.append(time.perf_counter())
        for i, name in enumerate(("background", "foreground", "people", "body", "filter")):
            times[name] = t[i + 1] - t[i]
        self._unfinished = _Unfinished(
            stamp_ns, grid, fg, tuple(zip(people, (p for _, p in fits), strict=True))
        )
        events = carried
        if not defer_finish:
            events = carried + self.finish(times)
        return SkeletonFrame(
            stamp_ns, people, events, times, int(fg.sum()), cloud.robot_pixels, rejected
        )

    @property
    def unfinished(self) -> bool:
        """Whether the last frame's gestures and background update are yet to run."""
        return self._unfinished is not None

    def finish(self, times: dict[str, float] | None = None) -> list[GestureEventData]:
        """Run the last frame's gestures and background update (if ``step`` left them);
        returns its gesture events. ``times`` (a frame's ``stage_s``) gets the seconds
        of each added to its ``gestures`` and ``background``."""
        u, self._unfinished = self._unfinished, None
        if u is None:
            return []
        t0 = time.perf_counter()
        events: list[GestureEventData] = []
        for est, person in u.people:
            joints = {n: est.positions_m[i] for i, n in enumerate(OUTPUT_JOINTS)}
            conf = {n: float(est.confidence[i]) for i, n in enumerate(OUTPUT_JOINTS)}
            events += person.gestures.step(u.stamp_ns, est.track_id, joints, conf)
        t1 = time.perf_counter()
        # The background learns only while nobody is tracked.
        self.background.update(u.grid_m, self._protect(u.foreground))
        if times is not None:
            times["gestures"] += t1 - t0
            times["background"] += time.perf_counter() - t1
        return events

    def _protect(self, fg: NDArray[np.bool_]) -> NDArray[np.bool_]:
        # While anyone is tracked the nearer foreground is theirs: it never becomes
        # background (cheap and safe); with nobody in view, foreground that holds
        # still for fill_frames does.
        return fg if self.tracker.tracks else np.zeros_like(fg)

    # --- per person ----------------------------------------------------------------
    def _fit(self, tr: BlobTrack, stamp_ns: int) -> PersonState:
        assert tr.blob is not None
        b, pts = self.s.body, tr.blob.points_m
        person = tr.state if isinstance(tr.state, PersonState) else None
        if person is None:
            to_cam = self.camera_m[:2] - tr.blob.centroid_m[:2]
            fit, lengths0 = self._initial_fit(pts, tr.blob.centroid_m, to_cam)  # facing it
            person = PersonState(
                JointFilter(len(OUTPUT_JOINTS), self.s.filter),
                GestureDetector(self.s.gestures),
                fit.x,
                lengths=None if b.learn_frames > 0 else lengths0,
                scaled_in_view=tr.blob.whole,
            )
            tr.state = person
        elif not person.scaled_in_view and tr.blob.whole:
            # Started on a body cut by the image (walking in from its side, the first
            # columns seen are a shoulder's) or by the background (coming back to where
            # they stood while it was learned, only what sticks out of that is seen):
            # now that all of it is seen, scale the body to it afresh.
            forward = torso_frame(person.x)[1][:2, 0]
            fit, lengths0 = self._initial_fit(pts, tr.blob.centroid_m, forward)
            person.add_jump(self._outputs(fit.x) - self._outputs(person.x))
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
            person.reanchor(x0, tr.blob.centroid_m, b.reanchor_m)
            lengths = person.lengths
            if lengths is None:
                lengths = (
                    np.median(np.array(person.samples), axis=0)
                    if person.samples
                    else tree_lengths(x0)
                )
            fit = fit_body(pts, x0, lengths, self.camera_m, b, b.iterations)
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
            reinit = b.reinit_every_frames > 0 and (turn + 3) % b.reinit_every_frames == 0
            if (arms and b.iterations > 0) or reinit:
                self._pending.append(
                    Hypotheses(
                        tr,
                        person,
                        pts,
                        tr.blob.centroid_m,
                        lengths,
                        fit,
                        arms if b.iterations > 0 else (),
                        reinit,
                        person.frames + 1,  # counted at the end of this fit
                    )
                )
            for side in arms:
                person.limb_unseen[f"arm_{side}"] = 0
        free = fit_body(pts, fit.x, None, self.camera_m, b, 1) if person.lengths is None else None
        if free is not None:
            person.samples.append(symmetric_lengths(tree_lengths(free.x)))
            if len(person.samples) >= b.learn_frames:
                person.lengths = np.median(np.array(person.samples), axis=0)
                fit.x = enforce_lengths(fit.x, person.lengths)
        person.x = person.keep_limbs(
            fit.x, fit.support, lengths_of(person, fit.x), b.limb_min_support
        )
        person.blob_offset_m = person.x[_J["spine_base"], :2] - tr.blob.centroid_m[:2]
        person.support = fit.support
        person.frames += 1
        person.last_ns = stamp_ns
        person.face_walk(tr.velocity_m_s, self.s.turn_speed_m_s)
        return person

    @property
    def pending_hypotheses(self) -> int:
        """People of the last frame whose other hypotheses :meth:`refine` has yet to try."""
        return len(self._pending)

    def refine(self) -> float:
        """Try the hypotheses the last frame scheduled (arms re-seeded, the body
        fitted afresh) on its points; a better one replaces the body's pose, and the
        joint filters jump with it at the next frame. Returns the seconds it took."""
        t0 = time.perf_counter()
        self.apply_hypotheses(self.try_hypotheses(self.take_hypotheses()))
        return time.perf_counter() - t0

    def take_hypotheses(self) -> list[Hypotheses]:
        """The hypotheses the last frame scheduled, taken out of the core: hand them to
        :meth:`try_hypotheses` (on any thread), its result to :meth:`apply_hypotheses`
        (on the core's), or drop them (the next frame then starts from the tracked fit)."""
        pending, self._pending = self._pending, []
        return pending

    def try_hypotheses(self, batch: list[Hypotheses]) -> list[Outcome]:
        """Fit each hypothesis of ``batch``; the better pose per person, where one won.

        Reads only what the batch holds and the core's fixed settings, so it may run on
        another thread while :meth:`step` runs the next frame; nothing is changed until
        :meth:`apply_hypotheses`."""
        return [try_hypotheses(h, self.camera_m, self.s.body) for h in batch]

    def apply_hypotheses(self, outcomes: list[Outcome]) -> int:
        """Put the winning hypotheses of :meth:`try_hypotheses` into the people's
        state; returns how many were applied. An outcome whose person has been
        tracked on a newer frame since (its pose moved on) is dropped."""
        applied = 0
        for o in outcomes:
            self.hypotheses_tried += o.tried
            if o.best is None or o.person.frames != o.frames:
                continue
            self.hypotheses_kept += 1
            applied += 1
            self._apply(o)
        return applied

    def _apply(self, o: Outcome) -> None:
        h, person, best = o.hypotheses, o.person, o.best
        assert best is not None
        b = self.s.body
        if o.fresh_won:
            person.limb_local.clear()
        before = self._outputs(person.x)
        person.x = person.keep_limbs(
            best.x, best.support, h.lengths, b.limb_min_support, count_unseen=False
        )
        person.support = best.support
        person.blob_offset_m = person.x[_J["spine_base"], :2] - h.centroid_m[:2]
        # The filters were turned with the body this frame already, if at all.
        person.face_walk(h.track.velocity_m_s, self.s.turn_speed_m_s, turn_filter=False)
        person.add_jump(self._outputs(person.x) - before)

    def _initial_fit(
        self, pts: Array, centroid_m: Array, facing_xy: Array, lengths: Array | None = None
    ) -> tuple[BodyFit, Array]:
        return initial_fit(pts, centroid_m, facing_xy, self.camera_m, self.s.body, lengths)

    def _outputs(self, x: Array) -> Array:
        """The output joints (``OUTPUT_JOINTS``) of tree pose ``x``."""
        return output_joints(x, self.s.body)

    def _filter(self, track_id: int, person: PersonState, stamp_ns: int) -> PersonEstimate:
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
