"""The background depth model of the empty cell and per-pixel change detection.

Each pixel keeps the farthest depth it has shown, robustly: the median of the
first ``learn_frames`` frames, then raised (never lowered) whenever a later frame
shows something farther for ``reveal_frames`` frames in a row. A person standing
in view while it learns is therefore forgotten as soon as they step away, and a
person standing still never becomes background. A pixel is foreground when its
depth is valid and nearer than the background by more than the depth error model
allows: ``k_sigma`` standard deviations of the noise (``coeff z^2``, [KINECT-ERR])
plus two disparity quantisation steps plus a fixed margin. A pixel with no
background (never valid) is foreground when it has depth now. Missing depth is
never foreground. A background may also be loaded (:meth:`BackgroundModel.load`).

The model may keep only every ``stride``-th pixel of each row and column (the
tracker reads no others): pixels are independent, so those it keeps behave exactly
as in a full model, at a ``stride**2``-th of the cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec
import numpy as np
from numpy.typing import NDArray

from kinematics.jit import njit
from sensors.pinhole import Intrinsics

__all__ = ["BackgroundFrame", "BackgroundModel", "BackgroundSettings"]

Array = NDArray[np.float64]
Mask = NDArray[np.bool_]


class BackgroundSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<name>.tracker.background]``.

    Attributes:
        learn_frames: Frames whose per-pixel median starts the model.
        reveal_frames: Frames in a row a pixel must read farther before the model moves back.
        fill_frames: Frames in a row a pixel without background (hidden while learning)
            must show depth outside the people and the robot before it becomes background.
        k_sigma: Noise standard deviations of the change threshold.
        noise_coeff_per_m: Depth noise ``sigma = coeff z^2`` (Kinect v1: 1.425e-3 /m).
        quant_coeff_per_m: Disparity quantisation step ``coeff z^2`` (Kinect v1: 3.07e-3 /m).
        margin_m: Fixed part of the threshold (clothes against a wall, flying pixels).
    """

    learn_frames: int = 10
    reveal_frames: int = 3
    fill_frames: int = 30
    k_sigma: float = 4.0
    noise_coeff_per_m: float = 1.425e-3
    quant_coeff_per_m: float = 3.07e-3
    margin_m: float = 0.06


#: Depths at or beyond this (or NaN, or 0) are no data.
_FAR_M = 1.0e6


@njit(cache=True)
def _threshold(z: float, k_sigma: float, noise: float, quant: float, margin: float) -> float:
    z2 = z * z
    return k_sigma * noise * z2 + 2.0 * quant * z2 + margin


@njit(cache=True)
def _foreground(
    depth: Array, bg: Array, k_sigma: float, noise: float, quant: float, margin: float, out: Mask
) -> None:  # pragma: no cover - compiled
    h, w = depth.shape
    for i in range(h):
        for j in range(w):
            z = depth[i, j]
            b = bg[i, j]
            if not 0.0 < z < _FAR_M:  # no data (0, NaN) or nonsense
                out[i, j] = False
            elif not b > 0.0:
                out[i, j] = True
            else:
                out[i, j] = z < b - _threshold(z, k_sigma, noise, quant, margin)


@njit(cache=True)
def _update(
    depth: Array,
    bg: Array,
    farther: NDArray[np.int32],
    protect: Mask,
    k_sigma: float,
    noise: float,
    quant: float,
    margin: float,
    reveal: int,
    fill: int,
) -> None:  # pragma: no cover - compiled
    h, w = depth.shape
    for i in range(h):
        for j in range(w):
            z = depth[i, j]
            b = bg[i, j]
            if protect[i, j] or not 0.0 < z < _FAR_M:
                farther[i, j] = 0
                continue
            if not b > 0.0:
                # No background yet (hidden while learning): fill it once it holds still.
                farther[i, j] += 1
                if farther[i, j] >= fill:
                    bg[i, j] = z
                    farther[i, j] = 0
            elif z > b + _threshold(z, k_sigma, noise, quant, margin):
                farther[i, j] += 1
                if farther[i, j] >= reveal:
                    bg[i, j] = z
                    farther[i, j] = 0
            else:
                farther[i, j] = 0


@njit(cache=True, nogil=True)
def _hidden_next_to(
    points: Array,
    depth_T_base: Array,
    base_T_depth: Array,
    f: Array,
    stride: int,
    grid: Array,
    fg: Mask,
    radius_m: float,
    above_m: float,
    k_sigma: float,
    noise: float,
    quant: float,
    margin: float,
) -> int:  # pragma: no cover - compiled
    fx, fy, cx, cy = f[0], f[1], f[2], f[3]
    gh, gw = grid.shape
    m, b = depth_T_base, base_T_depth
    n = points.shape[0]
    # Each point's box of the grid (rows i0:i1, columns j0:j1) and how deep a surface
    # beside it may be and go unseen; and the boxes' bounds.
    box = np.zeros((n, 4), dtype=np.int64)
    hides = np.zeros(n)
    bi0, bj0, bi1, bj1 = gh, gw, 0, 0
    for p in range(n):
        px, py, pz = points[p, 0], points[p, 1], points[p, 2]
        xc = m[0, 0] * px + m[0, 1] * py + m[0, 2] * pz + m[0, 3]
        yc = m[1, 0] * px + m[1, 1] * py + m[1, 2] * pz + m[1, 3]
        zc = m[2, 0] * px + m[2, 1] * py + m[2, 2] * pz + m[2, 3]
        if not zc > 1e-6:
            continue
        # The grid pixel the point came from (the foreground's back-projection, inverted).
        gi = round((fy * yc / zc + cy) / stride)
        gj = round((fx * xc / zc + cx) / stride)
        r = math.ceil(radius_m * min(fx, fy) / (zc * stride))
        i0, i1 = max(gi - r, 0), min(gi + r + 1, gh)
        j0, j1 = max(gj - r, 0), min(gj + r + 1, gw)
        if i0 >= i1 or j0 >= j1:
            continue
        box[p, 0], box[p, 1], box[p, 2], box[p, 3] = i0, i1, j0, j1
        hides[p] = zc + _threshold(zc, k_sigma, noise, quant, margin)
        bi0, bi1, bj0, bj1 = min(bi0, i0), max(bi1, i1), min(bj0, j0), max(bj1, j1)
    if bi0 >= bi1 or bj0 >= bj1:
        return 0
    # Within those bounds, the pixels that could hide a body (depth, not foreground,
    # above the floor: the floor meets the feet at their depth) and their running sums.
    h, w = bi1 - bi0, bj1 - bj0
    hider = np.zeros((h, w), dtype=np.bool_)
    sums = np.zeros((h + 1, w + 1), dtype=np.int32)
    for i in range(h):
        row = 0
        for j in range(w):
            gi, gj = bi0 + i, bj0 + j
            z = grid[gi, gj]
            if not fg[gi, gj] and 0.0 < z < _FAR_M:
                x_, y_ = (gj * stride - cx) * z / fx, (gi * stride - cy) * z / fy
                if b[2, 0] * x_ + b[2, 1] * y_ + b[2, 2] * z + b[2, 3] > above_m:
                    hider[i, j] = True
                    row += 1
            sums[i + 1, j + 1] = sums[i, j + 1] + row
    count = 0
    for p in range(n):
        i0, i1 = box[p, 0] - bi0, box[p, 1] - bi0
        j0, j1 = box[p, 2] - bj0, box[p, 3] - bj0
        # Most of a body's points have none near (inside it): four reads say so.
        if i0 >= i1 or sums[i1, j1] - sums[i0, j1] - sums[i1, j0] + sums[i0, j0] == 0:
            continue
        found = False
        for i in range(i0, i1):
            for j in range(j0, j1):
                if hider[i, j] and grid[bi0 + i, bj0 + j] <= hides[p]:
                    found = True
                    break
            if found:
                break
        count += found
    return count


@dataclass(frozen=True)
class BackgroundFrame:
    """One frame as the background model classified it: where a body could go unseen.

    Attributes:
        grid_m: The frame's depth on the model's grid (m; 0 or NaN: no data).
        foreground: Its foreground pixels (the model's :meth:`BackgroundModel.foreground`).
        settings: The model's thresholds.
        stride: The grid's step (pixels).
        k: The depth camera's intrinsics.
        base_T_depth: The camera's pose in the base frame (z up from the floor).
    """

    grid_m: Array
    foreground: Mask
    settings: BackgroundSettings
    stride: int
    k: Intrinsics
    base_T_depth: Array

    def hidden_next_to(
        self, points_m: Array, depth_T_base: Array, radius_m: float, above_m: float
    ) -> int:
        """How many of ``points_m`` (N, 3, base frame: a blob's voxels) lie within
        ``radius_m`` of a background pixel that could hide a body's surface at their
        depth: valid depth, not foreground, no farther than the point plus the change
        threshold (a surface there would not be told from the background), more than
        ``above_m`` above the floor. Such pixels next to a blob cut it as the image's
        edge does: something static at its depth or in front of it, or the model of
        someone who stood there while the background was learned.
        """
        pts = np.ascontiguousarray(points_m, dtype=np.float64).reshape(-1, 3)
        s, k = self.settings, self.k
        return int(
            _hidden_next_to(
                pts,
                np.ascontiguousarray(depth_T_base, dtype=np.float64),
                np.ascontiguousarray(self.base_T_depth, dtype=np.float64),
                np.array([k.fx, k.fy, k.cx, k.cy]),
                self.stride,
                np.ascontiguousarray(self.grid_m, dtype=np.float64),
                np.ascontiguousarray(self.foreground),
                radius_m,
                above_m,
                s.k_sigma,
                s.noise_coeff_per_m,
                s.quant_coeff_per_m,
                s.margin_m,
            )
        )


class BackgroundModel:
    """The background of one camera (depths in metres, 0 or NaN = no data).

    Args:
        shape: The camera's image (H, W), pixels.
        settings: Thresholds and frame counts.
        stride: Model every ``stride``-th pixel of each row and column only; masks
            (:meth:`foreground`, the ``protect`` of :meth:`update`) are on that grid,
            :attr:`grid_shape`. Depth images given to it may be whole or that grid.
    """

    def __init__(
        self, shape: tuple[int, int], settings: BackgroundSettings, stride: int = 1
    ) -> None:
        if stride < 1:
            raise ValueError(f"background stride = {stride}, must be >= 1")
        self.settings = settings
        self.shape = shape
        self.stride = stride
        self.grid_shape = (-(-shape[0] // stride), -(-shape[1] // stride))
        self._learning: list[Array] = []
        #: The background on the grid (m, 0 = none).
        self.depth_m: Array | None = None
        self._farther = np.zeros(self.grid_shape, dtype=np.int32)

    def _grid(self, depth_m: Array) -> Array:
        """The grid's pixels of a whole image (or the grid itself), contiguous floats
        (NaN is no data)."""
        if depth_m.shape == self.shape:
            s = self.stride
            return np.ascontiguousarray(depth_m[::s, ::s], dtype=float)
        if depth_m.shape == self.grid_shape:
            return np.ascontiguousarray(depth_m, dtype=float)
        raise ValueError(
            f"depth image is {depth_m.shape}, the camera is {self.shape} "
            f"(its stride-{self.stride} grid {self.grid_shape})"
        )

    @property
    def ready(self) -> bool:
        """Whether the model has been learned or loaded."""
        return self.depth_m is not None

    def load(self, depth_m: Array) -> None:
        """Use ``depth_m`` (H, W) as the background (e.g. an empty-cell capture)."""
        if depth_m.shape != self.shape:
            raise ValueError(f"background is {depth_m.shape}, the camera is {self.shape}")
        d = self._grid(depth_m)
        self.depth_m = np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(float)

    def learn(self, depth_m: Array, exclude: Mask | None = None) -> bool:
        """Add a learning frame (``exclude``: pixels of the grid to leave out, such as
        the robot).

        Returns:
            Whether the model is ready (learning is over).
        """
        if self.ready:
            return True
        g = self._grid(depth_m)
        d = np.where(np.isfinite(g) & (g > 0), g, np.nan)
        if exclude is not None:
            d[exclude] = np.nan
        self._learning.append(d)
        if len(self._learning) >= self.settings.learn_frames:
            stack = np.stack(self._learning)
            with np.errstate(all="ignore"):
                valid: Mask = np.asarray(np.isfinite(stack).any(axis=0))
                med = np.nanmedian(np.where(valid[None, :, :], stack, 0.0), axis=0)
            self.depth_m = np.where(valid, med, 0.0)
            self._learning.clear()
        return self.ready

    def foreground(self, depth_m: Array) -> Mask:
        """Pixels of the grid nearer than the background, :attr:`grid_shape`."""
        if self.depth_m is None:
            raise RuntimeError("the background is not learned yet")
        s = self.settings
        d = self._grid(depth_m)
        out = np.empty(self.grid_shape, dtype=np.bool_)
        _foreground(
            d, self.depth_m, s.k_sigma, s.noise_coeff_per_m, s.quant_coeff_per_m, s.margin_m, out
        )
        return out

    def update(self, depth_m: Array, protect: Mask) -> None:
        """Move the background back where the scene shows something farther for
        ``reveal_frames`` frames in a row, and fill pixels without one after ``fill_frames``;
        never under ``protect`` (the people and the robot; on the grid)."""
        if self.depth_m is None:
            return
        s = self.settings
        d = self._grid(depth_m)
        _update(
            d,
            self.depth_m,
            self._farther,
            np.ascontiguousarray(protect),
            s.k_sigma,
            s.noise_coeff_per_m,
            s.quant_coeff_per_m,
            s.margin_m,
            s.reveal_frames,
            s.fill_frames,
        )
