"""A person who comes back (issue 25): found again on what sticks out of a background
that learned them where they stood, and tracked then as well as on the first visit."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from configs import CONFIGS_DIR
from perception.skeleton.background import BackgroundFrame, BackgroundSettings
from perception.skeleton.core import TrackerSettings
from perception.skeleton.people import PeopleSettings, find_blobs
from perception.skeleton.voxel_clusters import voxel_down_sample
from tools.bench.skeleton_evaluate import CAMERA, run_on_sim, sim_two_visits

STRIDE = 3
Array = NDArray[np.float64]


def _plane(x_m: float) -> tuple[Array, Array]:
    """The stride grid's depth (m) of a wall at ``x_m`` in the base frame seen by
    :data:`CAMERA`, and where each grid pixel meets it (base frame, (H, W, 3))."""
    k, base_T_depth = CAMERA.depth, CAMERA.base_T_depth()
    v, u = np.mgrid[0 : k.height : STRIDE, 0 : k.width : STRIDE].astype(float)
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)
    dirs = rays @ base_T_depth[:3, :3].T
    depth = (x_m - base_T_depth[0, 3]) / dirs[..., 0]
    return depth, base_T_depth[:3, 3] + depth[..., None] * dirs


def _scene(
    beside_depth_m: float | None, beside_top_m: float = 1.7
) -> tuple[Array, BackgroundFrame]:
    """A body 3.8 m from the camera (a 0.25 m by 1.7 m patch, foreground) and beside
    it, not foreground, a patch as tall as ``beside_top_m`` at ``beside_depth_m`` (None:
    nothing; everything else reads no depth). Returns the body's voxels and the frame."""
    depth, at = _plane(3.0)
    body = (at[..., 1] > -0.25) & (at[..., 1] < 0.0) & (at[..., 2] > 0.0) & (at[..., 2] < 1.7)
    beside = (at[..., 1] >= 0.0) & (at[..., 1] < 0.25) & (at[..., 2] > 0.0)
    beside &= at[..., 2] < beside_top_m
    grid = np.where(body, depth, 0.0)
    if beside_depth_m is not None:
        grid = np.where(beside, depth + beside_depth_m, grid)
    frame = BackgroundFrame(
        grid, body, BackgroundSettings(), STRIDE, CAMERA.depth, CAMERA.base_T_depth()
    )
    return voxel_down_sample(at[body], 0.04), frame


def test_background_beside_a_body_at_its_depth_or_nearer_may_hide_more_of_it() -> None:
    depth_T_base = np.linalg.inv(CAMERA.base_T_depth())

    def hidden(beside_depth_m: float | None, beside_top_m: float = 1.7) -> int:
        pts, frame = _scene(beside_depth_m, beside_top_m)
        return frame.hidden_next_to(pts, depth_T_base, 0.04, 0.3)

    # The body's edge along the patch beside it: some 40 voxels up its height.
    assert hidden(0.0) > 20
    assert hidden(-0.5) > 20  # something nearer, in front of the body
    assert hidden(0.1) > 20  # within the change threshold at 3.8 m (0.23 m)
    assert hidden(None) == 0  # no depth beside it
    assert hidden(1.0) == 0  # a wall well behind: the body would be seen against it
    assert hidden(0.0, beside_top_m=0.25) == 0  # the floor (and what lies on it)


def test_a_blob_is_whole_only_when_the_background_hides_none_of_it() -> None:
    s = PeopleSettings(min_points=20)
    view = (np.linalg.inv(CAMERA.base_T_depth()), CAMERA.depth)
    for beside, whole in ((None, True), (1.0, True), (0.0, False)):
        pts, frame = _scene(beside)
        blobs, _ = find_blobs(pts, s, *view, frame)
        assert len(blobs) == 1 and blobs[0].in_view, beside
        assert blobs[0].whole == whole, (beside, blobs[0].hidden_points)
    # Without the frame, or with the check off, every blob in view is whole.
    pts, frame = _scene(0.0)
    assert find_blobs(pts, s, *view)[0][0].whole
    off = PeopleSettings(min_points=20, max_hidden_points=0)
    assert find_blobs(pts, off, *view, frame)[0][0].whole


def test_a_returning_person_is_tracked_as_well_as_on_their_first_visit() -> None:
    # The demo's case: the background learned while the person stood at the far end,
    # with nothing in range behind them, so it keeps them there. Back at that spot,
    # only what sticks out of it is seen (the track is dropped); turning to come in
    # again, a new track started on those pieces (1.25 m tall) and its bones stayed
    # scaled to them: MPJPE 0.22 m on the second visit against 0.022 m on the first.
    visits = sim_two_visits()
    split = visits.split_s
    acc = run_on_sim(
        CONFIGS_DIR,
        visits.people,
        visits.seconds,
        TrackerSettings(),
        learn_background=True,
        fps=15.0,
        keep_frames=True,
    )
    # At the far end the model hides them: the track is dropped (its id comes back by
    # re-identification, the body does not).
    far = [f for f in acc.results if abs(f.stamp_ns / 1e9 - split) < 1.0]
    assert sum(not f.people for f in far) > 5
    assert acc.count(to_s=split) > 60 and acc.count(from_s=split) > 40
    first, second = acc.mpjpe(to_s=split), acc.mpjpe(from_s=split)
    assert first < 0.04, first
    assert second < 1.5 * first, (first, second)
