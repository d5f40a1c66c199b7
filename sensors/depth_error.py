"""The depth error model of a structured-light camera ([KINECT-ERR], eqs. 8-12).

Depth comes from disparity, ``z = f b / d`` in the ideal form, so a disparity
error ``sigma_d`` gives ``sigma_z = z^2 sigma_d / (f b)``: it grows with z^2.
The x and y of a back-projected point are ``(u - cx) z / f`` and
``(v - cy) z / f``: they inherit the depth error (fully correlated with it)
plus the pixel's own error ``sigma_px``. The 3x3 covariance below is the first-
order propagation of (u, v, z) errors; it is the measurement noise the Kalman
filters use. ``coeff_per_m = sigma_d / (f b)`` is what the simulator's noise
model calls ``noise_coeff_per_m`` (1.425e-3 /m for a Kinect v1).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sensors.pinhole import Intrinsics

__all__ = ["PIXEL_SIGMA_PX", "depth_sigma_m", "point_covariance"]

Array = NDArray[np.float64]

#: A point's pixel position error (detection, quantisation) when no other is given.
PIXEL_SIGMA_PX = 0.5


def depth_sigma_m(z_m: Array, coeff_per_m: float = 1.425e-3) -> Array:
    """Depth standard deviation at depth ``z_m`` (m): ``coeff * z^2``."""
    sigma: Array = coeff_per_m * np.square(np.asarray(z_m, dtype=float))
    return sigma


def point_covariance(
    k: Intrinsics,
    u: Array,
    v: Array,
    z_m: Array,
    coeff_per_m: float = 1.425e-3,
    sigma_px: float = PIXEL_SIGMA_PX,
) -> Array:
    """Covariance (N, 3, 3) in m² of the camera-frame points back-projected from pixels.

    Args:
        k: Intrinsics (distortion is ignored: it changes the covariance by < 1 %).
        u: Pixel columns, (N,).
        v: Pixel rows, (N,).
        z_m: Depths, (N,), metres.
        coeff_per_m: Depth noise coefficient (``sigma_z = coeff z^2``).
        sigma_px: Pixel position error (detection, quantisation), pixels.
    """
    u, v, z = (np.asarray(a, dtype=float).ravel() for a in (u, v, z_m))
    sz = depth_sigma_m(z, coeff_per_m)
    xn, yn = (u - k.cx) / k.fx, (v - k.cy) / k.fy
    # J = d(x, y, z) / d(u, v, z) for x = xn z, y = yn z.
    jac = np.zeros((len(z), 3, 3))
    jac[:, 0, 0] = z / k.fx
    jac[:, 1, 1] = z / k.fy
    jac[:, 0, 2] = xn
    jac[:, 1, 2] = yn
    jac[:, 2, 2] = 1.0
    src = np.zeros((len(z), 3, 3))
    src[:, 0, 0] = src[:, 1, 1] = sigma_px**2
    src[:, 2, 2] = sz**2
    cov: Array = jac @ src @ np.transpose(jac, (0, 2, 1))
    return cov
