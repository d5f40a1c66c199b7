"""What a depth camera measures, as a model with switchable effects, for the
camera channels of the MCAP mode.

The room (floor, walls, table, fixture: the solids that never move) is rendered
once per camera from the configured pose on an ideal pinhole image larger than
the sensor's (a margin all round, so a distorted or displaced camera still finds
the surface its pixels see): points, normals, incidence and the distance to the
nearest depth edge. A measured pixel's ray goes through the camera's lens model
(``dist``, of which ``k1``, ``k2`` are parameters) and pose (the configured one
composed with ``depth_T_true``: ``rx, ry, rz`` roll-pitch-yaw and ``tx, ty, tz``);
it meets the room where the ray crosses the local plane of the rendered surface
(three plane intersections converge for the displacements of a pose error). The
depth seen there is then read ``scale`` long plus ``offset_m``, with white noise
of standard deviation ``noise_coeff_per_m * z^2`` (and the millimetre rounding of
the 16UC1 image, and the disparity step if the camera quantises), and is missing
outside ``[range_min_m, range_max_m]``, beyond ``max_incidence_deg``, or on dark
materials: the same effects, in the same order, as sim/depth_effects.py.

Every parameter's baseline ("off") is the cell config's own value, so the
diagnosis names what the configured simulator leaves out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import distance_transform_edt

from kinematics.jit import njit
from kinematics.transforms import rpy_to_matrix
from sensors.pinhole import Intrinsics, pixel_rays, undistort
from sim.depth_effects import DepthEffects
from sim.raycast import Raycaster
from sim.scene import CameraSpec, SimSettings, static_solids

__all__ = [
    "GEOMETRY",
    "PARAMS",
    "Geometry",
    "StaticView",
    "baseline_params",
    "geometry",
    "noise_sigma",
    "static_view",
    "valid_probability",
]

Array = NDArray[np.float64]

#: Parameter names in vector order.
PARAMS = (
    "scale",
    "offset_m",
    "k1",
    "k2",
    "rx_rad",
    "ry_rad",
    "rz_rad",
    "tx_m",
    "ty_m",
    "tz_m",
    "noise_coeff_per_m",
    "range_min_m",
    "range_max_m",
    "max_incidence_deg",
)
GEOMETRY = ("k1", "k2", "rx_rad", "ry_rad", "rz_rad", "tx_m", "ty_m", "tz_m")
MM_VAR = (1e-3) ** 2 / 12.0  # the 16UC1 image's millimetre rounding
EPS = 1e-4  # no probability of a missing pixel is exactly 0 or 1
_RANGE_OFF = 1e3  # range_max_m meaning "no limit"


@dataclass
class StaticView:
    """The room from the configured camera on an enlarged ideal pinhole image.

    Attributes:
        spec: The configured camera.
        k: Its depth intrinsics (the sensor's image).
        margin: Extra pixels on each side of the enlarged image.
        points: Camera-frame points, (H + 2m, W + 2m, 3), NaN where nothing is hit.
        normals: Unit surface normals there (towards the camera).
        edge_px: Distance to the nearest depth edge, crease or hole, pixels.
        cos_incidence: |cos| of the incidence angle.
        material: Material id (-1 = nothing).
        effects: The configured depth effects (the baseline).
        base_T_depth: The configured pose (with any configured extrinsic offset).
    """

    spec: CameraSpec
    k: Intrinsics
    margin: int
    points: Array
    normals: Array
    edge_px: Array
    cos_incidence: Array
    material: NDArray[np.int32]
    effects: DepthEffects
    base_T_depth: Array

    _surface: NDArray[np.float32] | None = None

    def surface(self) -> NDArray[np.float32]:
        """Points, normals and edge distance interleaved per pixel, (H, W, 8) float32
        (one cache line per pixel for the intersection's bilinear reads)."""
        if self._surface is None:
            s = np.zeros((*self.points.shape[:2], 8), dtype=np.float32)
            s[..., 0:3] = self.points
            s[..., 3:6] = self.normals
            s[..., 6] = self.edge_px
            self._surface = s
        return self._surface

    def enlarged(self) -> Intrinsics:
        """The enlarged pinhole's intrinsics."""
        m = self.margin
        return Intrinsics(
            width=self.k.width + 2 * m,
            height=self.k.height + 2 * m,
            fx=self.k.fx,
            fy=self.k.fy,
            cx=self.k.cx + m,
            cy=self.k.cy + m,
        )


def static_view(spec: CameraSpec, settings: SimSettings, margin_frac: float = 0.2) -> StaticView:
    """Render the room of ``settings`` from camera ``spec`` (see the module docstring)."""
    k = spec.depth
    margin = round(margin_frac * max(k.width, k.height))
    big = Intrinsics(
        width=k.width + 2 * margin,
        height=k.height + 2 * margin,
        fx=k.fx,
        fy=k.fy,
        cx=k.cx + margin,
        cy=k.cy + margin,
    )
    base_T_depth = spec.rendered_base_T_depth()
    depth_T_base: Array = np.asarray(np.linalg.inv(base_T_depth), dtype=np.float64)
    rays = pixel_rays(big)
    rc = Raycaster(rays, big.fx, big.fy, big.cx, big.cy)
    buf = rc.render(static_solids(settings), depth_T_base)
    z = buf.depth_m
    hit = np.isfinite(z)
    u, v = np.meshgrid(np.arange(big.width, dtype=float), np.arange(big.height, dtype=float))
    xn, yn = (u - big.cx) / big.fx, (v - big.cy) / big.fy
    pts = np.stack([xn * z, yn * z, z], axis=-1)
    pts[~hit] = np.nan
    normals = _normals(pts)
    edge = ~hit | ~np.all(np.isfinite(normals), axis=-1)
    ids = buf.object_id
    for axis in (0, 1):
        dz = np.abs(np.diff(np.where(hit, z, 0.0), axis=axis))
        jump = (dz > 0.01 + 0.02 * np.minimum(_trim(z, axis, 0), _trim(z, axis, 1))) | (
            np.diff(ids, axis=axis) != 0
        )
        dn = np.sum(_trim(normals, axis, 0) * _trim(normals, axis, 1), axis=-1)
        jump |= ~(dn > 0.995)  # a crease (NaN counts as one)
        if axis == 0:
            edge[:-1] |= jump
            edge[1:] |= jump
        else:
            edge[:, :-1] |= jump
            edge[:, 1:] |= jump
    edge_px = distance_transform_edt(~edge).astype(float)
    return StaticView(
        spec,
        k,
        margin,
        pts,
        normals,
        edge_px,
        buf.cos_incidence,
        buf.material,
        spec.depth_effects(),
        base_T_depth,
    )


def _trim(a: Array, axis: int, side: int) -> Array:
    n = a.shape[axis]
    sl = slice(0, n - 1) if side == 0 else slice(1, n)
    return a[sl] if axis == 0 else a[:, sl]


def _normals(p: Array) -> Array:
    du = np.full_like(p, np.nan)
    dv = np.full_like(p, np.nan)
    du[:, 1:-1] = p[:, 2:] - p[:, :-2]
    dv[1:-1] = p[2:] - p[:-2]
    n = np.cross(du, dv)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / norm
    flip = np.sum(n * p, axis=-1) > 0  # point the normal at the camera
    n[flip] *= -1.0
    out: Array = np.asarray(n, dtype=np.float64)
    return out


def baseline_params(view: StaticView) -> Array:
    """The configured camera as a parameter vector (:data:`PARAMS` order)."""
    e = view.effects
    d = view.k.dist
    lim = e.range_limits
    return np.array(
        [
            e.scale,
            e.offset_m,
            d[0],
            d[1],
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            e.noise_coeff_per_m if e.noise else 0.0,
            e.range_min_m if lim else 0.0,
            e.range_max_m if lim else _RANGE_OFF,
            e.max_incidence_deg if e.grazing_dropout else 90.0,
        ]
    )


@dataclass
class Geometry:
    """Where the measured pixels meet the room."""

    z_m: Array  # depth along the true camera's axis (NaN = no valid surface)
    u: Array  # where on the enlarged ideal image (pixels)
    v: Array
    cos_incidence: Array
    material: NDArray[np.int32]

    @property
    def valid(self) -> NDArray[np.bool_]:
        """Pixels with a surface away from edges."""
        out: NDArray[np.bool_] = np.isfinite(self.z_m)
        return out


@njit(cache=True)
def _intersect(
    surface: NDArray[np.float32],
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    xn: Array,
    yn: Array,
    rot: Array,
    o: Array,
    lam_out: Array,
    u_out: Array,
    v_out: Array,
    edge_out: Array,
) -> None:  # pragma: no cover - compiled
    h, w = surface.shape[0], surface.shape[1]
    s = np.empty(7)
    for i in range(xn.shape[0]):
        d0 = rot[0, 0] * xn[i] + rot[0, 1] * yn[i] + rot[0, 2]
        d1 = rot[1, 0] * xn[i] + rot[1, 1] * yn[i] + rot[1, 2]
        d2 = rot[2, 0] * xn[i] + rot[2, 1] * yn[i] + rot[2, 2]
        uu = fx * (o[0] + d0) / (o[2] + d2) + cx  # where the ray crosses z = 1 (about)
        vv = fy * (o[1] + d1) / (o[2] + d2) + cy
        lam = np.nan
        for it in range(4):
            if not (uu >= 0.0 and vv >= 0.0 and uu <= w - 1.001 and vv <= h - 1.001):
                lam = np.nan
                break
            i0, j0 = int(vv), int(uu)
            a, b = vv - i0, uu - j0
            for c in range(7):
                s[c] = (
                    surface[i0, j0, c] * (1 - a) * (1 - b)
                    + surface[i0, j0 + 1, c] * (1 - a) * b
                    + surface[i0 + 1, j0, c] * a * (1 - b)
                    + surface[i0 + 1, j0 + 1, c] * a * b
                )
            edge_out[i] = s[6]
            if it == 0:
                # the configured camera's pixel on this ray: start from its depth
                lam = (s[2] - o[2]) / d2
            den = s[3] * d0 + s[4] * d1 + s[5] * d2
            lam = (s[3] * (s[0] - o[0]) + s[4] * (s[1] - o[1]) + s[5] * (s[2] - o[2])) / den
            if not np.isfinite(lam):
                break
            x2 = o[2] + lam * d2
            if x2 <= 1e-6:
                lam = np.nan
                break
            if it < 3:
                uu = fx * (o[0] + lam * d0) / x2 + cx
                vv = fy * (o[1] + lam * d1) / x2 + cy
        lam_out[i] = lam
        u_out[i] = uu
        v_out[i] = vv


def geometry(
    view: StaticView, xd: Array, yd: Array, x: Array, min_edge_px: float = 2.0
) -> Geometry:
    """The room seen by measured pixels with normalised (distorted) coordinates
    ``xd, yd`` for parameters ``x`` (:data:`PARAMS` order)."""
    p = dict(zip(PARAMS, x, strict=True))
    dist = (p["k1"], p["k2"], *view.k.dist[2:])
    # Ten fixed-point steps: the fit calls this per evaluation, and its distortion is small.
    xn, yn = undistort(xd, yd, dist, iterations=10) if any(dist) else (xd, yd)
    rot = rpy_to_matrix(p["rx_rad"], p["ry_rad"], p["rz_rad"])
    o = np.array([p["tx_m"], p["ty_m"], p["tz_m"]])
    big = view.enlarged()
    n = len(xn)
    lam, uu, vv, edge = (np.empty(n) for _ in range(4))
    edge[:] = 0.0
    _intersect(
        view.surface(),
        big.fx,
        big.fy,
        big.cx,
        big.cy,
        np.ascontiguousarray(xn, dtype=float),
        np.ascontiguousarray(yn, dtype=float),
        rot,
        o,
        lam,
        uu,
        vv,
        edge,
    )
    ok = np.isfinite(lam) & (lam > 0.05) & (edge >= min_edge_px)
    ui = np.clip(np.rint(np.nan_to_num(uu)), 0, big.width - 1).astype(np.int64)
    vi = np.clip(np.rint(np.nan_to_num(vv)), 0, big.height - 1).astype(np.int64)
    return Geometry(
        np.where(ok, lam, np.nan),
        uu,
        vv,
        view.cos_incidence[vi, ui],
        view.material[vi, ui],
    )


def noise_sigma(view: StaticView, z: Array, x: Array) -> Array:
    """Standard deviation of a measured depth at true depth ``z`` (m)."""
    c = float(x[PARAMS.index("noise_coeff_per_m")])
    var = (c * z * z) ** 2 + MM_VAR
    e = view.effects
    if e.quantize:
        var = var + (z * z * abs(e.disparity_c1)) ** 2 / 12.0
    out: Array = np.sqrt(var)
    return out


def _bin_edge(limit: float, e: DepthEffects, upper: bool) -> float:
    """The noisy depth at which a quantising camera's rounded depth crosses ``limit``:
    the edge between the last disparity bin inside the limit and the first outside."""
    if limit <= 0.0 or limit >= _RANGE_OFF:
        return limit
    c1, c0 = e.disparity_c1, e.disparity_c0
    d = (1.0 / limit - c0) / c1  # the disparity at the limit (c1 < 0: far = small d)
    # bins whose depth 1 / (c1 k + c0) is inside: k >= ceil(d) for a far limit
    k = math.ceil(d - 1e-12) if upper else math.floor(d + 1e-12)
    edge = k - 0.5 if upper else k + 0.5
    return float(1.0 / (c1 * edge + c0))


def valid_probability(view: StaticView, g: Geometry, mean: Array, sigma: Array, x: Array) -> Array:
    """Probability that a pixel has data (range limits, grazing incidence, dark
    materials), clipped to ``[EPS, 1 - EPS]``."""
    from scipy.special import ndtr

    p = dict(zip(PARAMS, x, strict=True))
    prob = np.ones_like(mean)
    e = view.effects
    if p["range_max_m"] < _RANGE_OFF or p["range_min_m"] > 0.0:
        # the range is checked after the noise and the disparity rounding, before the
        # millimetre rounding: on the noisy depth, against the rounding's bin edge
        hi, lo = p["range_max_m"], p["range_min_m"]
        if e.quantize:
            hi, lo = _bin_edge(hi, e, upper=True), _bin_edge(lo, e, upper=False)
        noise = np.maximum(p["noise_coeff_per_m"] * mean * mean, 1e-4)
        prob = ndtr((hi - mean) / noise) - ndtr((lo - mean) / noise)
    if p["max_incidence_deg"] < 90.0:
        prob = np.where(g.cos_incidence < math.cos(math.radians(p["max_incidence_deg"])), 0.0, prob)
    if e.dark_dropout and e.dark_materials:
        dark = np.isin(g.material, e.dark_materials)
        prob = np.where(dark, prob * (1.0 - e.dark_dropout_prob), prob)
    out: Array = np.clip(prob, EPS, 1.0 - EPS)
    return out
