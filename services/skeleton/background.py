"""The background depth model of the empty cell and per-pixel change detection.

Each pixel keeps the farthest depth it has shown, robustly: the median of the
first ``learn_frames`` frames, then raised (never lowered) whenever a later frame
shows something farther for ``reveal_frames`` frames in a row. A person standing
in view while it learns is therefore forgotten as soon as they step away, and a
person standing still never becomes background. A pixel is foreground when its
depth is valid and nearer than the background by more than the depth error model
allows: ``k_sigma`` standard deviations of the noise (``coeff z^2``, seed 000)
plus two disparity quantisation steps plus a fixed margin. A pixel with no
background (never valid) is foreground when it has depth now. Missing depth is
never foreground. A background may also be loaded (:meth:`BackgroundModel.load`).

The model may keep only every ``stride``-th pixel of each row and column (the
tracker reads no others): pixels are independent, so those it keeps behave exactly
as in a full model, at a ``stride**2``-th of the cost.
"""

from __future__ import annotations

import msgspec
import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["BackgroundModel", "BackgroundSettings"]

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
