"""Kinect v1 raw disparity <-> depth.

Two published models, both for the 11-bit raw value ``d`` (2047 = no data):

- [HRI-3D] eq. 8 (Magnenat's fit): ``z = 0.1236 * tan(d / 2842.5 + 1.1863)`` m;
- the inverse-linear form (Burrus' fit): ``z = 1 / (c1 * d + c0)`` m with
  ``c1 = -0.0030711016``, ``c0 = 3.3309495161``.

They are fits to different devices and differ by 2-9 cm over 0.5-4 m (the tan
form reads ~5 cm longer at 1.5-2 m and 9 cm shorter at 4 m), so a cell should
fit its own constants. The depth step between neighbouring raw values is
``dz = z^2 * |c1|`` (about 12 mm at 2 m), the disparity quantisation a real
Kinect shows.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "C0",
    "C1",
    "NO_DATA",
    "depth_from_disparity_linear",
    "depth_from_disparity_tan",
    "disparity_from_depth_linear",
    "quantize_depth",
]

Array = NDArray[np.float64]
NO_DATA = 2047
C1 = -0.0030711016
C0 = 3.3309495161


def depth_from_disparity_linear(d: Array, c1: float = C1, c0: float = C0) -> Array:
    """Depth in metres from raw disparity, inverse-linear model; NaN where d = 2047."""
    d = np.asarray(d, dtype=float)
    z = 1.0 / (c1 * d + c0)
    return np.where((d >= NO_DATA) | (z <= 0), np.nan, z)


def disparity_from_depth_linear(z_m: Array, c1: float = C1, c0: float = C0) -> Array:
    """Raw (real-valued) disparity of depth ``z_m``."""
    return (1.0 / np.asarray(z_m, dtype=float) - c0) / c1


def depth_from_disparity_tan(d: Array) -> Array:
    """Depth in metres from raw disparity, [HRI-3D] eq. 8; NaN where d = 2047."""
    d = np.asarray(d, dtype=float)
    z = 0.1236 * np.tan(d / 2842.5 + 1.1863)
    return np.where((d >= NO_DATA) | (z <= 0), np.nan, z)


def quantize_depth(z_m: Array, c1: float = C1, c0: float = C0) -> Array:
    """Depth as a Kinect reports it: through an integer raw disparity and back."""
    d = np.clip(np.rint(disparity_from_depth_linear(z_m, c1, c0)), 0, NO_DATA - 1)
    return 1.0 / (c1 * d + c0)
