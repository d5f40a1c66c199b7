"""People from the foreground cloud: voxel downsampling and DBSCAN
(:mod:`perception.skeleton.voxel_clusters`, open3d's algorithms compiled), blob
checks, and tracks with stable ids (association by distance to a Kalman prediction).

Blobs nearer than ``merge_m`` on the floor are one person (the arm, or a gap in
the depth, can cut a body in two). A blob is a person if it has ``min_points``
voxels, stands ``min_height_m`` tall and is no wider than ``max_width_m``. Each
track's floor position runs through a constant-velocity filter; blobs are
assigned to the tracks' predictions, nearest pair first, within ``gate_m``.
A new blob starts a tentative track, reported once seen ``confirm_frames`` times,
or at once when the whole body is in view (``confirm_height_m`` tall from the
floor up, twice ``min_points``, clear of the image's edges: a noise blob or a body
cut by the frame is none of these). A blob in view is also *whole* when none of it
borders background that could hide more of the body (at its depth or nearer): only a
whole blob's top is the person's height. A confirmed track also takes a *weak* blob near its
prediction (tall and narrow, ``weak_points_fraction`` of ``min_points``), which
never starts a track. A track unseen for ``lost_after_s`` is dropped (the person
left); for ``reid_s`` after, a new track confirmed within ``reid_m`` of where it was
last seen, of the same height (``reid_height_m``), takes back its id (the person
stepped out of view and came back).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import msgspec
import numpy as np
from numpy.typing import NDArray

from kinematics.kalman_bank import KalmanBank
from perception.skeleton.background import BackgroundFrame
from perception.skeleton.blob_kernels import blob_extent, footprint_margin_px
from perception.skeleton.voxel_clusters import cell_means, dbscan, voxel_down_sample
from sensors.pinhole import Intrinsics

__all__ = ["Blob", "BlobTrack", "BlobTracker", "PeopleSettings", "find_blobs"]

Array = NDArray[np.float64]

#: A blob centroid's measurement covariance (1, 3, 3), m²: 5 cm each way.
_CENTROID_R = np.eye(3)[None] * 0.05**2
_ONE_VALID = np.array([True])
_CENTROID_R.flags.writeable = _ONE_VALID.flags.writeable = False  # shared by every track


class PeopleSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<name>.tracker.people]``.

    Attributes:
        voxel_m: Voxel size of the downsampled cloud.
        dbscan_eps_m: DBSCAN neighbourhood radius.
        dbscan_min_points: DBSCAN core point neighbours.
        cluster_voxel_m: DBSCAN runs on a grid this coarse (0: on the voxels), each
            voxel taking its cell's label: its neighbour search then has far fewer
            points, and the clusters are as accurate (docs/bench.md).
        coarse_min_points: DBSCAN core point neighbours on the coarse grid (an arm is
            one cell wide there).
        merge_m: Blobs closer than this on the floor (centroids) are merged.
        min_points: Fewest voxels of a person.
        min_height_m: Smallest vertical extent of a person.
        max_width_m: Largest horizontal extent of a person.
        gate_m: Largest distance from a track's prediction to its blob.
        confirm_frames: Detections before a track is reported.
        confirm_height_m: A new blob *fully in view* is a person from its first frame
            (no confirmation delay): this tall (head to feet), twice ``min_points``,
            its lowest point within ``confirm_floor_m`` of the floor (the feet seen)
            and its image footprint ``confirm_border_px`` clear of the image's edges
            (not cut by the frame); 0: off.
        confirm_floor_m: See ``confirm_height_m`` (also: the whole body is in view).
        confirm_border_px: See ``confirm_height_m`` (also: the whole body is in view).
        max_hidden_points: A blob wholly in view is also *whole* (all of the body is
            seen: its top is the person's height, its bones are scaled to it) unless
            this many of its voxels lie next to background pixels that could hide more
            of the body (at its depth or nearer, above ``confirm_floor_m``; see
            :meth:`~perception.skeleton.background.BackgroundFrame.hidden_next_to`):
            something static it stands against or behind, or the background's model
            of someone who stood there while it was learned; 0: every blob wholly in
            view is whole.
        weak_points_fraction: A confirmed track takes a blob of this fraction of
            ``min_points`` near its prediction (a person at the far end of the range
            whose torso is as deep as the wall behind).
        lost_after_s: A track unseen this long is dropped.
        reid_s: A confirmed track dropped at most this long ago gives its id back to
            a new track that starts near where it was last seen: a person who steps
            out of view and comes back keeps their id (whoever holds what by track
            id keeps it); 0: off.
        reid_m: ... within this distance on the floor of where it was last seen ...
        reid_height_m: ... and whose height is within this of its height (the one
            bone-length measure the tracker has: the body's bones are scaled to it).
        sigma_accel_m_s2: Acceleration noise of the floor-position filter.
    """

    voxel_m: float = 0.04
    dbscan_eps_m: float = 0.12
    dbscan_min_points: int = 4
    cluster_voxel_m: float = 0.08
    coarse_min_points: int = 2
    merge_m: float = 0.45
    min_points: int = 60
    min_height_m: float = 0.7
    max_width_m: float = 1.6
    gate_m: float = 0.8
    confirm_frames: int = 2
    confirm_height_m: float = 1.2
    confirm_floor_m: float = 0.3
    confirm_border_px: float = 8.0
    max_hidden_points: int = 3
    weak_points_fraction: float = 0.5
    lost_after_s: float = 0.5
    reid_s: float = 8.0
    reid_m: float = 1.0
    reid_height_m: float = 0.12
    sigma_accel_m_s2: float = 3.0


@dataclass
class Blob:
    """One person-sized cluster: its voxel points (base frame) and centroid."""

    points_m: Array
    centroid_m: Array
    #: Too few points for a new person, kept for a confirmed track near it.
    weak: bool = False
    #: The whole body in the image: the feet at the floor, clear of the image's edges.
    in_view: bool = False
    #: In view, tall and full: a person from its first frame.
    full: bool = False
    #: Its voxels next to background that could hide more of the body (counted only
    #: for a blob in view).
    hidden_points: int = 0
    #: In view and none of it hidden by the background (see
    #: ``PeopleSettings.max_hidden_points``): its height is the person's.
    whole: bool = False


def find_blobs(
    points_m: Array,
    s: PeopleSettings,
    depth_T_base: Array | None = None,
    k: Intrinsics | None = None,
    background: BackgroundFrame | None = None,
) -> tuple[list[Blob], int]:
    """Person blobs in a foreground cloud (N, 3, base frame, z up from the floor); also
    the number of clusters rejected. With the camera (``depth_T_base``, ``k``) a blob
    fully in view is marked ``full`` (see ``PeopleSettings.confirm_height_m``); with the
    frame's ``background`` too, a blob in view that it hides none of is ``whole`` (see
    ``PeopleSettings.max_hidden_points``; without it every blob in view is)."""
    if len(points_m) < s.min_points:
        return [], 0
    pts = voxel_down_sample(points_m, s.voxel_m)
    labels = _clusters(pts, s)
    n = int(labels.max()) + 1 if len(labels) else 0
    # Each cluster's voxels in their order (as ``pts[labels == i]``), by one stable sort.
    order = np.argsort(labels, kind="stable")
    ends = np.searchsorted(labels[order], np.arange(n + 1)).tolist()
    groups = [pts[order[a:b]] for a, b in itertools.pairwise(ends) if b - a >= 5]
    # Merge clusters standing on the same spot of floor (a body cut in two).
    # Each merged group with its extent (lowest, highest corner, mean), kept for below.
    merged: list[tuple[Array, tuple[Array, Array, Array]]] = []
    for g in sorted(groups, key=len, reverse=True):
        ext = blob_extent(g)
        for m, (mg, mext) in enumerate(merged):
            if math.hypot(*(ext[2][:2] - mext[2][:2])) < s.merge_m:
                both = np.vstack([mg, g])
                merged[m] = (both, blob_extent(both))
                break
        else:
            merged.append((g, ext))
    blobs, rejected = [], 0
    for g, (lo, hi, mean) in merged:
        width = math.hypot(*(hi[:2] - lo[:2]))
        tall, narrow = hi[2] - lo[2] >= s.min_height_m, width <= s.max_width_m
        if len(g) < s.min_points or not tall or not narrow:
            rejected += 1
            if tall and narrow and len(g) >= s.weak_points_fraction * s.min_points:
                blobs.append(Blob(points_m=g, centroid_m=mean, weak=True))
            continue
        in_view = (
            depth_T_base is not None
            and k is not None
            and lo[2] <= s.confirm_floor_m
            and footprint_margin_px(g, depth_T_base, k) >= s.confirm_border_px
        )
        hidden = 0
        if in_view and background is not None and s.max_hidden_points > 0:
            assert depth_T_base is not None
            hidden = background.hidden_next_to(g, depth_T_base, s.voxel_m, s.confirm_floor_m)
        whole = in_view and (s.max_hidden_points <= 0 or hidden < s.max_hidden_points)
        full = (
            in_view
            and s.confirm_height_m > 0
            and len(g) >= 2 * s.min_points
            and hi[2] - lo[2] >= s.confirm_height_m
        )
        blobs.append(Blob(g, mean, in_view=in_view, full=full, hidden_points=hidden, whole=whole))
    return blobs, rejected


def _clusters(pts: Array, s: PeopleSettings) -> NDArray[np.int64]:
    """DBSCAN labels of the voxels ``pts`` (-1: noise), run on a coarser grid of
    ``cluster_voxel_m`` when that is set (DBSCAN's neighbour search was the largest
    cost of a frame; each voxel takes its coarse cell's label)."""
    if s.cluster_voxel_m <= s.voxel_m:
        return dbscan(pts, s.dbscan_eps_m, s.dbscan_min_points)
    cents, inv = cell_means(pts, s.cluster_voxel_m)
    coarse = dbscan(cents, s.dbscan_eps_m, s.coarse_min_points)
    out: NDArray[np.int64] = coarse[inv]
    return out


@dataclass
class BlobTrack:
    """A tracked person's blob.

    Attributes:
        track_id: Stable id.
        filter: Constant-velocity filter of the centroid (one 3-D point).
        hits: Frames with a blob.
        last_seen_ns: Stamp of the last blob.
        blob: The blob of the current frame (None if unseen this frame).
        state: Whatever the caller keeps per person (the body fit).
        height_m: The person's height (the tops of the whole blobs, smoothed; 0 until
            one is).
        confirmed: Reported (seen ``confirm_frames`` times or fully in view at once).
        reidentified_from_ns: If the track took back a departed track's id: when that
            one was last seen.
    """

    track_id: int
    filter: KalmanBank
    hits: int = 1
    last_seen_ns: int = 0
    blob: Blob | None = None
    state: object = field(default=None)
    height_m: float = 0.0
    confirmed: bool = False
    reidentified_from_ns: int | None = None

    def see(self, blob: Blob, stamp_ns: int) -> None:
        """This frame's blob."""
        self.blob, self.hits, self.last_seen_ns = blob, self.hits + 1, stamp_ns
        self._height(blob)

    def _height(self, blob: Blob) -> None:
        if blob.weak or not blob.whole:  # the top of a cut body need not be the head's
            return
        top = float(blob.points_m[:, 2].max())
        self.height_m = top if self.height_m == 0.0 else 0.8 * self.height_m + 0.2 * top

    @property
    def velocity_m_s(self) -> Array:
        """The centroid's filtered velocity."""
        v: Array = self.filter.x[0, 3:].copy()
        return v


@dataclass(frozen=True)
class _Departed:
    """A confirmed track that was dropped: where and when it was last seen."""

    track_id: int
    xy_m: Array
    height_m: float
    last_seen_ns: int


class BlobTracker:
    """Tracks of person blobs across frames."""

    def __init__(self, settings: PeopleSettings) -> None:
        self.s = settings
        self.tracks: list[BlobTrack] = []
        self.departed: list[_Departed] = []
        self._next_id = 1

    def _new_filter(self) -> KalmanBank:
        return KalmanBank(1, 3, sigma_accel=self.s.sigma_accel_m_s2, lost_after_s=1e9)

    def step(self, blobs: list[Blob], stamp_ns: int) -> list[BlobTrack]:
        """Assign this frame's blobs to tracks; returns the confirmed tracks seen now."""
        r = _CENTROID_R
        for t in self.tracks:
            t.filter.predict(stamp_ns)
            t.blob = None
        preds = np.array([t.filter.positions[0] for t in self.tracks]).reshape(-1, 3)
        cents = np.array([b.centroid_m for b in blobs]).reshape(-1, 3)
        used: set[int] = set()
        taken: set[int] = set()
        weak = np.array([b.weak for b in blobs], dtype=bool)
        confirmed = np.array([t.hits >= self.s.confirm_frames for t in self.tracks], dtype=bool)
        if len(preds) and len(cents):
            cost = np.linalg.norm(preds[:, None, :2] - cents[None, :, :2], axis=2)
            # A weak blob goes only to a confirmed track, after the full blobs.
            cost[~confirmed[:, None] & weak[None, :]] = np.inf
            cost[:, weak] += 1e3
            # Greedy by distance: optimal for the few, well-separated people of a cell.
            for flat in np.argsort(cost, axis=None):
                ti, bi = divmod(int(flat), cost.shape[1])
                if ti in taken or bi in used or cost[ti, bi] - 1e3 * weak[bi] > self.s.gate_m:
                    continue
                taken.add(ti)
                used.add(bi)
                t = self.tracks[ti]
                t.filter.update(cents[bi][None], r, _ONE_VALID, stamp_ns)
                t.see(blobs[bi], stamp_ns)
        for bi, b in enumerate(blobs):
            if bi in used or b.weak:
                continue
            f = self._new_filter()
            f.update(b.centroid_m[None], r, _ONE_VALID, stamp_ns)
            t = BlobTrack(self._next_id, f, hits=0, last_seen_ns=stamp_ns)
            t.see(b, stamp_ns)
            t.hits = self.s.confirm_frames if b.full else 1
            self.tracks.append(t)
            self._next_id += 1
        lost = int(self.s.lost_after_s * 1e9)
        keep = []
        for t in self.tracks:
            if stamp_ns - t.last_seen_ns <= lost and (t.hits >= self.s.confirm_frames or t.blob):
                keep.append(t)
            elif t.confirmed:
                self.departed.append(
                    _Departed(
                        t.track_id, t.filter.positions[0, :2].copy(), t.height_m, t.last_seen_ns
                    )
                )
        self.tracks = keep
        self.departed = [
            d for d in self.departed if stamp_ns - d.last_seen_ns <= self.s.reid_s * 1e9
        ]
        for t in self.tracks:
            if not t.confirmed and t.hits >= self.s.confirm_frames:
                t.confirmed = True
                self._reidentify(t)
        return [t for t in self.tracks if t.blob is not None and t.confirmed]

    def _reidentify(self, t: BlobTrack) -> None:
        """Give a newly confirmed track the id of the nearest departed one that was
        last seen within ``reid_m`` of it, at most ``reid_s`` ago, of its height (when
        both heights are known: someone coming back in from the image's side is cut by
        it)."""
        xy = t.filter.positions[0, :2]
        near = [
            (float(np.linalg.norm(d.xy_m - xy)), i)
            for i, d in enumerate(self.departed)
            if np.linalg.norm(d.xy_m - xy) <= self.s.reid_m
            and (
                d.height_m == 0.0
                or t.height_m == 0.0
                or abs(d.height_m - t.height_m) <= self.s.reid_height_m
            )
        ]
        if not near:
            return
        d = self.departed.pop(min(near)[1])
        t.track_id, t.reidentified_from_ns = d.track_id, d.last_seen_ns
