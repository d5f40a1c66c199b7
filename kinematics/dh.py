"""Standard Denavit-Hartenberg link transforms."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["dh_matrix", "static_part"]


def dh_matrix(theta_rad: float, d_m: float, a_m: float, alpha_rad: float) -> NDArray[np.float64]:
    """``Rz(theta) Tz(d) Tx(a) Rx(alpha)``: frame i-1 -> frame i, standard DH."""
    ct, st = math.cos(theta_rad), math.sin(theta_rad)
    ca, sa = math.cos(alpha_rad), math.sin(alpha_rad)
    return np.array(
        [
            [ct, -st * ca, st * sa, a_m * ct],
            [st, ct * ca, -ct * sa, a_m * st],
            [0.0, sa, ca, d_m],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def static_part(a_m: float, alpha_rad: float) -> NDArray[np.float64]:
    """``Tx(a) Rx(alpha)``: the part of a DH link after the joint's rotation."""
    ca, sa = math.cos(alpha_rad), math.sin(alpha_rad)
    return np.array(
        [
            [1.0, 0.0, 0.0, a_m],
            [0.0, ca, -sa, 0.0],
            [0.0, sa, ca, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
