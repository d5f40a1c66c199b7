"""The other hypotheses of a tracked body (arms re-seeded on the cloud's extremities,
the body fitted afresh from the standing template), tried on a frame's points after its
skeletons are out; a winner that explains the points better seeds the next frame.

Pure functions of what a :class:`Hypotheses` holds and the fixed settings, so they may
run on another thread while the tracker's core steps the next frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from perception.skeleton.body_fit import BodyFit, fit_body
from perception.skeleton.body_model import (
    BodySettings,
    enforce_lengths,
    template_pose,
    torso_frame,
    tree_lengths,
)
from perception.skeleton.extremities import reseed_arms
from perception.skeleton.people import BlobTrack
from perception.skeleton.person import PersonState, explains_better

__all__ = ["Hypotheses", "Outcome", "initial_fit", "try_hypotheses"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Hypotheses:
    """What :meth:`perception.skeleton.core.SkeletonCore.refine` is to try for one person
    of the last frame."""

    track: BlobTrack
    person: PersonState
    points_m: Array
    centroid_m: Array
    lengths: Array
    #: The frame's tracked fit, which a hypothesis must beat.
    fit: BodyFit
    arms: tuple[str, ...]
    reinit: bool
    #: The person's frame count once this frame's fit is in (``PersonState.frames``):
    #: an outcome is applied only to the pose it was tried against.
    frames: int


@dataclass(frozen=True)
class Outcome:
    """What :func:`try_hypotheses` found for one person."""

    hypotheses: Hypotheses
    person: PersonState
    frames: int
    #: Hypotheses fitted.
    tried: int
    #: The pose that explains the points better than the tracked fit, or None.
    best: BodyFit | None
    #: Whether the winner is the body fitted afresh from the template.
    fresh_won: bool


def initial_fit(
    pts: Array,
    centroid_m: Array,
    facing_xy: Array,
    camera_m: Array,
    b: BodySettings,
    lengths: Array | None = None,
) -> tuple[BodyFit, Array]:
    """A body fitted from the standing template: as tall as the blob, facing
    ``facing_xy``, its pelvis 0.1 m behind the blob's centroid as the camera at
    ``camera_m`` sees it (the centroid of a body's visible surface), its limbs seeded on
    the geodesic extremities if that explains the cloud better; with the template's bone
    lengths (scaled to the blob) unless ``lengths`` are given. Returns the fit and the
    bone lengths (m)."""
    to_cam = camera_m[:2] - centroid_m[:2]
    back = 0.1 * to_cam / (np.linalg.norm(to_cam) + 1e-12)
    x0 = template_pose(float(pts[:, 2].max()), centroid_m[:2] - back, facing_xy, b)
    if lengths is None:
        lengths = tree_lengths(x0)
    else:
        x0 = enforce_lengths(x0, lengths)
    fit = fit_body(pts, x0, lengths, camera_m, b, b.init_iterations)
    seeded = reseed_arms(x0, pts, lengths) if b.init_iterations > 0 else x0
    if not np.array_equal(seeded, x0):
        again = fit_body(pts, seeded, lengths, camera_m, b, b.init_iterations)
        if explains_better(again, fit, pts, b):
            fit = again
    return fit, lengths


def try_hypotheses(h: Hypotheses, camera_m: Array, b: BodySettings) -> Outcome:
    """Fit one person's hypotheses; the outcome holds the better pose, if one won."""
    pts = h.points_m
    best, tried = h.fit, 0
    if h.arms:
        seeded = reseed_arms(best.x, pts, h.lengths, h.arms)
        if not np.array_equal(seeded, best.x):
            tried += 1
            again = fit_body(pts, seeded, h.lengths, camera_m, b, b.iterations)
            if explains_better(again, best, pts, b):
                best = again
    fresh_won = False
    if h.reinit:
        tried += 1
        forward = torso_frame(best.x)[1][:2, 0]
        fresh, _ = initial_fit(pts, h.centroid_m, forward, camera_m, b, h.lengths)
        if explains_better(fresh, best, pts, b):
            best, fresh_won = fresh, True
    won = None if best is h.fit else best
    return Outcome(h, h.person, h.frames, tried, won, fresh_won)
