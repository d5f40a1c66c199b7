"""The camera effects the diagnosis can name, the depth samples they are judged on, and
the likelihood of a set of effects (``-2 log L``, summed): a pixel with data contributes
a Gaussian of its residual against the model's depth, with the model's noise (mixed
with a 1e-3 uniform outlier density over 10 m, so a stray person or a flying pixel
costs a bounded amount), plus ``-2 log P(data)``; a pixel without data contributes
``-2 log P(missing)``."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from diagnosis.camera_model import (
    PARAMS,
    Geometry,
    StaticView,
    geometry,
    noise_sigma,
    valid_probability,
)

__all__ = [
    "CAMERA_EFFECTS",
    "FIT_SAMPLES",
    "OUTLIER",
    "OUTLIER_DENSITY",
    "PARAM_BOUNDS",
    "CameraData",
    "CameraEffect",
    "Evaluation",
    "Window",
    "evaluate",
]

Array = NDArray[np.float64]
Mask = NDArray[np.bool_]

OUTLIER = 1e-3
OUTLIER_DENSITY = 0.1  # per metre: uniform over 10 m
FIT_SAMPLES = 20000  # training samples the least squares of the means uses


@dataclass(frozen=True)
class CameraEffect:
    """A candidate camera effect: which parameters it frees, what exposes it."""

    name: str
    params: tuple[str, ...]
    kind: str  # "mean" | "noise" | "dropout"
    exposed_by: str  # "depth" | "image_radius" | "image_position"
    description: str
    scale: tuple[float, ...]  # parameter scales for the least squares


CAMERA_EFFECTS: dict[str, CameraEffect] = {
    e.name: e
    for e in (
        CameraEffect(
            "depth_scale_bias",
            ("scale",),
            "mean",
            "depth",
            "depth reads long or short in proportion to the depth",
            (1e-3,),
        ),
        CameraEffect(
            "depth_offset",
            ("offset_m",),
            "mean",
            "depth",
            "depth reads long or short by a constant",
            (1e-3,),
        ),
        CameraEffect(
            "lens_distortion",
            ("k1", "k2"),
            "mean",
            "image_radius",
            "radial lens distortion (k1, k2) the calibration leaves out",
            (1e-2, 1e-2),
        ),
        CameraEffect(
            "extrinsic_offset",
            ("rx_rad", "ry_rad", "rz_rad", "tx_m", "ty_m", "tz_m"),
            "mean",
            "image_position",
            "the camera's pose differs from its calibration (rotation and translation)",
            (1e-3,) * 6,
        ),
        CameraEffect(
            "depth_noise_quadratic",
            ("noise_coeff_per_m",),
            "noise",
            "depth",
            "depth noise with standard deviation growing as z^2",
            (1e-4,),
        ),
        CameraEffect(
            "depth_dropout",
            ("range_min_m", "range_max_m", "max_incidence_deg"),
            "dropout",
            "depth",
            "depth missing outside a range or at grazing incidence",
            (0.1, 0.1, 1.0),
        ),
    )
}

PARAM_BOUNDS = {
    "scale": (0.8, 1.25),
    "offset_m": (-0.3, 0.3),
    "k1": (-1.0, 1.0),
    "k2": (-2.0, 2.0),
    "rx_rad": (-0.2, 0.2),
    "ry_rad": (-0.2, 0.2),
    "rz_rad": (-0.2, 0.2),
    "tx_m": (-0.3, 0.3),
    "ty_m": (-0.3, 0.3),
    "tz_m": (-0.3, 0.3),
}


@dataclass
class CameraData:
    """The samples of one camera.

    Attributes:
        view: The room from the configured camera.
        xd: Normalised (distorted) x of each sample's pixel.
        yd: Normalised y.
        z: Measured depth, m (0 = no data).
        t_s: Frame time of each sample, s from the start of the recording.
        px: Pixel (u, v) of each sample in the sensor image, (N, 2).
        train: Training sample indices.
        held: Held-out sample indices.
        base: The configured parameters (:data:`PARAMS` order).
    """

    view: StaticView
    xd: Array
    yd: Array
    z: Array
    t_s: Array
    px: Array
    train: NDArray[np.int64]
    held: NDArray[np.int64]
    base: Array

    @property
    def radius(self) -> Array:
        """Normalised image radius of each sample."""
        out: Array = np.hypot(self.xd, self.yd)
        return out


@dataclass
class Evaluation:
    """A parameter vector's predictions at some samples."""

    geometry: Geometry
    mean: Array
    sigma: Array
    p_valid: Array
    nll: Array  # -2 log L per sample (NaN where the model sees no valid surface)
    present: Mask  # measured data there

    @property
    def residual(self) -> Array:
        """Measured minus predicted depth (NaN where missing or not valid)."""
        out: Array = np.where(self.present & np.isfinite(self.mean), self.zm - self.mean, np.nan)
        return out

    zm: Array = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True)
class Window:
    """An effect present only in frames ``start_s <= t <= end_s`` (s from the start of
    the recording); outside them its parameters are the configured ones."""

    effect: str
    start_s: float
    end_s: float


def evaluate(
    data: CameraData, x: Array, idx: NDArray[np.int64], window: Window | None = None
) -> Evaluation:
    """Predictions and per-sample ``-2 log L`` of parameters ``x`` at samples ``idx``."""
    if window is not None:
        inside = (data.t_s[idx] >= window.start_s) & (data.t_s[idx] <= window.end_s)
        out = x.copy()
        for q in CAMERA_EFFECTS[window.effect].params:
            out[PARAMS.index(q)] = data.base[PARAMS.index(q)]
        a, b = evaluate(data, x, idx), evaluate(data, out, idx)
        ga, gb = a.geometry, b.geometry
        g = Geometry(
            np.where(inside, ga.z_m, gb.z_m),
            np.where(inside, ga.u, gb.u),
            np.where(inside, ga.v, gb.v),
            np.where(inside, ga.cos_incidence, gb.cos_incidence),
            np.where(inside, ga.material, gb.material),
        )
        m = [
            np.where(inside, u, v)
            for u, v in (
                (a.mean, b.mean),
                (a.sigma, b.sigma),
                (a.p_valid, b.p_valid),
                (a.nll, b.nll),
            )
        ]
        return Evaluation(g, m[0], m[1], m[2], m[3], a.present, a.zm)
    g = geometry(data.view, data.xd[idx], data.yd[idx], x)
    p = dict(zip(PARAMS, x, strict=True))
    mean = p["scale"] * g.z_m + p["offset_m"]
    sigma = noise_sigma(data.view, np.nan_to_num(mean, nan=1.0), x)
    pv = valid_probability(data.view, g, np.nan_to_num(mean, nan=1.0), sigma, x)
    z = data.z[idx]
    present = z > 0
    r = (z - mean) / sigma
    dens = (1 - OUTLIER) * np.exp(-0.5 * r * r) / (math.sqrt(2 * math.pi) * sigma) + (
        OUTLIER * OUTLIER_DENSITY
    )
    nll = np.where(present, -2.0 * np.log(dens) - 2.0 * np.log(pv), -2.0 * np.log1p(-pv))
    nll = np.where(g.valid, nll, np.nan)
    return Evaluation(g, mean, sigma, pv, nll, present, z)
