"""People from the foreground cloud: voxel downsampling and DBSCAN (open3d), blob
checks, and tracks with stable ids (association by distance to a Kalman prediction).

Blobs nearer than ``merge_m`` on the floor are one person (the arm, or a gap in
the depth, can cut a body in two). A blob is a person if it has ``min_points``
voxels, stands ``min_height_m`` tall and is no wider than ``max_width_m``. Each
track's floor position runs through a constant-velocity filter; blobs are
assigned to the tracks' predictions, nearest pair first, within ``gate_m``.
A new blob starts a tentative track, reported once seen ``confirm_frames`` times,
or, if ``confirm_height_m`` is set, at once when it is that tall and has twice
``min_points`` (a noise blob is neither). A confirmed track also takes a *weak* blob near its
prediction (tall and narrow, ``weak_points_fraction`` of ``min_points``), which
never starts a track. A track unseen for ``lost_after_s`` is dropped (the person
left).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import msgspec
import numpy as np
import open3d as o3d
from numpy.typing import NDArray

from kinematics.kalman_bank import KalmanBank

__all__ = ["Blob", "BlobTrack", "BlobTracker", "PeopleSettings", "find_blobs"]

Array = NDArray[np.float64]


class PeopleSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<name>.tracker.people]``.

    Attributes:
        voxel_m: Voxel size of the downsampled cloud.
        dbscan_eps_m: DBSCAN neighbourhood radius.
        dbscan_min_points: DBSCAN core point neighbours.
        merge_m: Blobs closer than this on the floor (centroids) are merged.
        min_points: Fewest voxels of a person.
        min_height_m: Smallest vertical extent of a person.
        max_width_m: Largest horizontal extent of a person.
        gate_m: Largest distance from a track's prediction to its blob.
        confirm_frames: Detections before a track is reported.
        confirm_height_m: A new blob this tall with twice ``min_points`` is a person
            from its first frame (no confirmation delay); 0: off. Off by default: on,
            URFD's first frame is found, but 3 simulated people were fitted worse
            (MPJPE 0.077 against 0.047 m; a fit started one frame earlier, on a
            partly hidden body, kept one arm wrong).
        weak_points_fraction: A confirmed track takes a blob of this fraction of
            ``min_points`` near its prediction (a person at the far end of the range
            whose torso is as deep as the wall behind).
        lost_after_s: A track unseen this long is dropped.
        sigma_accel_m_s2: Acceleration noise of the floor-position filter.
    """

    voxel_m: float = 0.04
    dbscan_eps_m: float = 0.12
    dbscan_min_points: int = 4
    merge_m: float = 0.45
    min_points: int = 60
    min_height_m: float = 0.7
    max_width_m: float = 1.6
    gate_m: float = 0.8
    confirm_frames: int = 2
    confirm_height_m: float = 0.0
    weak_points_fraction: float = 0.5
    lost_after_s: float = 0.5
    sigma_accel_m_s2: float = 3.0


@dataclass
class Blob:
    """One person-sized cluster: its voxel points (base frame) and centroid."""

    points_m: Array
    centroid_m: Array
    #: Too few points for a new person, kept for a confirmed track near it.
    weak: bool = False
    #: Tall and full enough to be a person from its first frame.
    big: bool = False


def find_blobs(points_m: Array, s: PeopleSettings) -> tuple[list[Blob], int]:
    """Person blobs in a foreground cloud (N, 3); also the number of clusters rejected."""
    if len(points_m) < s.min_points:
        return [], 0
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_m))
    down = pcd.voxel_down_sample(s.voxel_m)
    pts = np.asarray(down.points)
    labels = np.asarray(down.cluster_dbscan(s.dbscan_eps_m, s.dbscan_min_points))
    n = int(labels.max()) + 1 if len(labels) else 0
    groups = [pts[labels == i] for i in range(n)]
    groups = [g for g in groups if len(g) >= 5]
    # Merge clusters standing on the same spot of floor (a body cut in two).
    merged: list[Array] = []
    cents: list[Array] = []
    for g in sorted(groups, key=len, reverse=True):
        c = g[:, :2].mean(axis=0)
        for k, ck in enumerate(cents):
            if np.linalg.norm(c - ck) < s.merge_m:
                merged[k] = np.vstack([merged[k], g])
                cents[k] = merged[k][:, :2].mean(axis=0)
                break
        else:
            merged.append(g)
            cents.append(c)
    blobs, rejected = [], 0
    for g in merged:
        lo, hi = g.min(axis=0), g.max(axis=0)
        width = float(np.linalg.norm(hi[:2] - lo[:2]))
        tall, narrow = hi[2] - lo[2] >= s.min_height_m, width <= s.max_width_m
        if len(g) < s.min_points or not tall or not narrow:
            rejected += 1
            if tall and narrow and len(g) >= s.weak_points_fraction * s.min_points:
                blobs.append(Blob(points_m=g, centroid_m=g.mean(axis=0), weak=True))
            continue
        big = (
            s.confirm_height_m > 0
            and len(g) >= 2 * s.min_points
            and hi[2] - lo[2] >= s.confirm_height_m
        )
        blobs.append(Blob(points_m=g, centroid_m=g.mean(axis=0), big=big))
    return blobs, rejected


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
    """

    track_id: int
    filter: KalmanBank
    hits: int = 1
    last_seen_ns: int = 0
    blob: Blob | None = None
    state: object = field(default=None)

    @property
    def velocity_m_s(self) -> Array:
        """The centroid's filtered velocity."""
        v: Array = self.filter.x[0, 3:].copy()
        return v


class BlobTracker:
    """Tracks of person blobs across frames."""

    def __init__(self, settings: PeopleSettings) -> None:
        self.s = settings
        self.tracks: list[BlobTrack] = []
        self._next_id = 1

    def _new_filter(self) -> KalmanBank:
        return KalmanBank(1, 3, sigma_accel=self.s.sigma_accel_m_s2, lost_after_s=1e9)

    def step(self, blobs: list[Blob], stamp_ns: int) -> list[BlobTrack]:
        """Assign this frame's blobs to tracks; returns the confirmed tracks seen now."""
        r = np.eye(3) * 0.05**2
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
            cost[np.ix_(~confirmed, weak)] = np.inf
            cost[:, weak] += 1e3
            # Greedy by distance: optimal for the few, well-separated people of a cell.
            for flat in np.argsort(cost, axis=None):
                ti, bi = divmod(int(flat), cost.shape[1])
                if ti in taken or bi in used or cost[ti, bi] - 1e3 * weak[bi] > self.s.gate_m:
                    continue
                taken.add(ti)
                used.add(bi)
                t = self.tracks[ti]
                t.filter.update(cents[bi][None], r[None], np.array([True]), stamp_ns)
                t.blob, t.hits, t.last_seen_ns = blobs[bi], t.hits + 1, stamp_ns
        for bi, b in enumerate(blobs):
            if bi in used or b.weak:
                continue
            f = self._new_filter()
            f.update(b.centroid_m[None], r[None], np.array([True]), stamp_ns)
            hits = self.s.confirm_frames if b.big else 1
            self.tracks.append(
                BlobTrack(self._next_id, f, hits=hits, last_seen_ns=stamp_ns, blob=b)
            )
            self._next_id += 1
        lost = int(self.s.lost_after_s * 1e9)
        self.tracks = [
            t
            for t in self.tracks
            if stamp_ns - t.last_seen_ns <= lost and (t.hits >= self.s.confirm_frames or t.blob)
        ]
        return [t for t in self.tracks if t.blob is not None and t.hits >= self.s.confirm_frames]
