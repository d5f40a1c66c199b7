"""A Kinect v1's raw disparity <-> depth model, either published form, with its inverse
and a fit of a cell's own constants (``hricell calibrate disparity``).

- ``tan`` ([HRI-3D] eq. 8, Magnenat's fit): ``z = a tan(d / b + c)``, with the paper's
  ``a = 0.1236 m``, ``b = 2842.5``, ``c = 1.1863``; inverse ``d = b (atan(z / a) - c)``.
- ``inverse_linear`` (Burrus' fit): ``z = 1 / (c1 d + c0)``, ``c1 = -0.0030711016``,
  ``c0 = 3.3309495161``; inverse ``d = (1 / z - c0) / c1``.

``d`` is the 11-bit raw value (2047 = no data); ``z`` metres along the optical axis.
The paper gives eq. 8 with no inverse and no way to fit it; the two published sets of
constants are fits to different devices and differ by 2-9 cm over 0.5-4 m
(:mod:`sensors.disparity`), so a cell measures its own: raw disparities of a plane or a
board at known distances, fitted by least squares in depth (each form's constants), the
form with the smaller RMS named the better explanation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.errors import CalibrationError
from sensors.disparity import C0, C1, NO_DATA

__all__ = ["DisparityFit", "DisparityModel", "fit_disparity_models"]

Array = NDArray[np.float64]


class DisparityModel(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One raw disparity <-> depth model (a Kinect v1's).

    Attributes:
        form: ``tan`` ([HRI-3D] eq. 8) or ``inverse_linear``.
        a_m, b, c: The tan form's constants (the paper's by default).
        c1, c0: The inverse-linear form's constants (Burrus' by default), 1/m.
    """

    form: Literal["tan", "inverse_linear"] = "inverse_linear"
    a_m: float = 0.1236
    b: float = 2842.5
    c: float = 1.1863
    c1: float = C1
    c0: float = C0

    def depth_m(self, d: Array) -> Array:
        """Depth (m) of raw disparities ``d``; NaN for no data (2047) or a value the
        model maps to no positive depth."""
        d = np.asarray(d, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.form == "tan":
                z = self.a_m * np.tan(d / self.b + self.c)
                # past the tangent's pole the model wraps to negative or huge depths
                z = np.where(d / self.b + self.c < np.pi / 2, z, np.nan)
            else:
                z = 1.0 / (self.c1 * d + self.c0)
        return np.where((d >= NO_DATA) | ~(z > 0), np.nan, z)

    def disparity(self, z_m: Array) -> Array:
        """The (real-valued) raw disparity of depth ``z_m``: the model's inverse."""
        z = np.asarray(z_m, dtype=float)
        if self.form == "tan":
            return self.b * (np.arctan(z / self.a_m) - self.c)
        return (1.0 / z - self.c0) / self.c1


@dataclass(frozen=True)
class DisparityFit:
    """A form's fit to measured (disparity, depth) pairs.

    Attributes:
        model: The fitted model.
        rms_m: RMS of its depth residuals, metres.
        max_m: Largest absolute residual, metres.
    """

    model: DisparityModel
    rms_m: float
    max_m: float


def _fit(model: DisparityModel, d: Array, z: Array) -> DisparityFit:
    r = model.depth_m(d) - z
    if not np.isfinite(r).all():
        r = np.where(np.isfinite(r), r, 1e3)
    return DisparityFit(model, float(np.sqrt(np.mean(r**2))), float(np.max(np.abs(r))))


def fit_disparity_models(d: Array, z_m: Array) -> dict[str, DisparityFit]:
    """Each form's constants fitted to raw disparities ``d`` at known depths ``z_m``.

    The inverse-linear form is linear in ``1/z`` (a first solve), then both are fitted
    in depth by least squares (scipy's ``least_squares``, the tan form started from the
    paper's constants), so their RMS compare in metres.

    Raises:
        CalibrationError: Fewer than 4 pairs, values that are not finite, no data
            values (2047), or depths not all positive.
    """
    from scipy.optimize import least_squares

    d = np.asarray(d, dtype=float).ravel()
    z = np.asarray(z_m, dtype=float).ravel()
    if len(d) != len(z) or len(d) < 4:
        raise CalibrationError(f"disparity fit: {len(d)} pairs, at least 4 needed")
    if not (np.isfinite(d).all() and np.isfinite(z).all()) or (z <= 0).any():
        raise CalibrationError("disparity fit: values not finite, or depths not all > 0 m")
    if (d >= NO_DATA).any() or (d < 0).any():
        raise CalibrationError(f"disparity fit: raw disparities outside [0, {NO_DATA - 1}]")
    if np.ptp(z) < 0.2:
        raise CalibrationError(
            f"disparity fit: the depths span {np.ptp(z):.3f} m; 0.2 m at least is needed "
            "to tell the forms apart"
        )
    c1, c0 = np.polyfit(d, 1.0 / z, 1)
    lin = least_squares(lambda p: 1.0 / (p[0] * d + p[1]) - z, [c1, c0], method="lm")
    start = DisparityModel(form="tan")

    def tan_residual(p: Array) -> Array:
        r: Array = p[0] * np.tan(d / p[1] + p[2]) - z
        return r

    tan = least_squares(tan_residual, [start.a_m, start.b, start.c], method="lm")
    return {
        "inverse_linear": _fit(
            DisparityModel(form="inverse_linear", c1=float(lin.x[0]), c0=float(lin.x[1])), d, z
        ),
        "tan": _fit(
            DisparityModel(form="tan", a_m=float(tan.x[0]), b=float(tan.x[1]), c=float(tan.x[2])),
            d,
            z,
        ),
    }
