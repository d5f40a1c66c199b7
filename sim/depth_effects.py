"""What a real depth camera does to a perfect depth image: switchable, parameterised effects.

Each effect is off in the ideal simulator and on in the realistic one. All
randomness comes from the generator passed in, so a seed repeats a run.
"""

from __future__ import annotations

from typing import Annotated, TypeVar

import msgspec
import numpy as np
from numpy.typing import NDArray

from kinematics.jit import njit
from sensors.disparity import C0, C1
from sim.raycast import Buffers

__all__ = [
    "IDEAL_DEPTH",
    "REALISTIC_DEPTH",
    "DepthEffects",
    "NoisePool",
    "apply_depth_effects",
    "depth_std_m",
    "measured_depth_mm",
    "to_depth_mm",
]

Array = NDArray[np.float64]
_Out = TypeVar("_Out", NDArray[np.float64], NDArray[np.uint16])


class DepthEffects(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Depth sensor effects.

    Attributes:
        noise: Gaussian depth noise with std ``noise_coeff_per_m * z^2`` ([KINECT-ERR] eqs 8-12).
        noise_coeff_per_m: 1.425e-3 /m (= 1.425e-6 /mm: sigma 5.7 mm at 2 m).
        quantize: Round through the integer raw disparity (step ``z^2 |c1|``).
        disparity_c1: Inverse-linear disparity model slope.
        disparity_c0: Its offset.
        range_limits: No data (0) outside [range_min_m, range_max_m].
        range_min_m: Nearest valid depth.
        range_max_m: Farthest valid depth.
        grazing_dropout: No data where the surface is seen at more than
            ``max_incidence_deg`` from its normal (the IR pattern is not reflected back).
        max_incidence_deg: The incidence limit.
        dark_dropout: No data on materials in ``dark_materials`` with probability
            ``dark_dropout_prob`` (dark or shiny surfaces absorb or mirror the IR).
        dark_materials: Material ids that are dark or reflective.
        dark_dropout_prob: Per-pixel probability.
        flying_pixels: Pixels on a depth edge take a value between the two sides
            with probability ``flying_prob``.
        flying_prob: Per edge-pixel probability.
        edge_jump_m: A depth step this large between neighbours is an edge.
        scale: Depth reads this factor long (1 = unbiased), a calibration error.
        offset_m: Constant depth offset.
    """

    noise: bool = False
    noise_coeff_per_m: Annotated[float, msgspec.Meta(ge=0.0)] = 1.425e-3
    quantize: bool = False
    disparity_c1: float = C1
    disparity_c0: float = C0
    range_limits: bool = False
    range_min_m: Annotated[float, msgspec.Meta(ge=0.0)] = 0.5
    range_max_m: Annotated[float, msgspec.Meta(gt=0.0)] = 4.5
    grazing_dropout: bool = False
    max_incidence_deg: Annotated[float, msgspec.Meta(gt=0.0, le=90.0)] = 80.0
    dark_dropout: bool = False
    dark_materials: tuple[int, ...] = ()
    dark_dropout_prob: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.9
    flying_pixels: bool = False
    flying_prob: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.5
    edge_jump_m: Annotated[float, msgspec.Meta(gt=0.0)] = 0.1
    scale: Annotated[float, msgspec.Meta(gt=0.0)] = 1.0
    offset_m: float = 0.0


IDEAL_DEPTH = DepthEffects()
REALISTIC_DEPTH = DepthEffects(
    noise=True,
    quantize=True,
    range_limits=True,
    grazing_dropout=True,
    dark_dropout=True,
    dark_materials=(9,),
    flying_pixels=True,
)


#: Uniforms drawn at a time for the pixels that need one (a frame's depth steps and
#: dark surfaces take a few thousand).
_UNIFORM_CHUNK = 16384


def depth_std_m(z_m: Array, effects: DepthEffects) -> Array:
    """The noise model's depth standard deviation at depth ``z_m``."""
    return effects.noise_coeff_per_m * np.square(z_m)


class NoisePool:
    """Standard normals drawn once; each frame's noise field is a window of them at a
    random offset.

    Drawing a 640x480 frame's normals takes longer than all the other effects together
    (docs/bench.md, ``sim.depth_effects_ms_per_frame``). Every pixel of every frame
    still gets an exact N(0, 1) value, and a pixel's values in two frames differ unless
    their offsets coincide (probability ``1 / (pool - pixels)``); what a window shares
    with another frame's is the same field moved by a random number of pixels, which
    no consumer of one camera's frames can tell from fresh noise.

    Args:
        rng: Where the pool and each frame's offset come from (a seed repeats a run).
        pixels: The largest frame's pixel count.
        frames: Pool size in frames.
    """

    def __init__(self, rng: np.random.Generator, pixels: int, frames: int = 8) -> None:
        if pixels <= 0 or frames < 2:
            raise ValueError(f"NoisePool needs pixels > 0 and frames >= 2, got {pixels}, {frames}")
        self.values = rng.standard_normal(pixels * frames, dtype=np.float32)

    def field(self, shape: tuple[int, int], rng: np.random.Generator) -> NDArray[np.float32]:
        """A (H, W) window of the pool at an offset drawn from ``rng``."""
        n = shape[0] * shape[1]
        if n > len(self.values):
            raise ValueError(f"a {shape} frame needs {n} normals, the pool has {len(self.values)}")
        o = int(rng.integers(0, len(self.values) - n + 1))
        return self.values[o : o + n].reshape(shape)


@njit(cache=True, nogil=True)  # drawn on the simulator's render thread
def _effects_kernel(
    depth: NDArray[np.float64],
    cosi: NDArray[np.float64],
    material: NDArray[np.int32],
    dark: NDArray[np.bool_],
    params: NDArray[np.float64],
    flags: NDArray[np.bool_],
    gauss: NDArray[np.float32],
    uni: NDArray[np.float32],
    pos: int,
    start: int,
    out: NDArray[np.float64] | NDArray[np.uint16],
    in_mm: bool,
) -> tuple[int, int]:  # pragma: no cover - compiled
    """The effects from pixel ``start`` (row-major index) on; the uniforms are taken from
    ``uni`` at ``pos`` on, in pixel order, by the pixels that need them. Returns (-1, the
    next unused uniform) when done, or (the pixel to go on from, the next unused uniform)
    when fewer than a pixel's three are left. ``out`` is metres (float64) or, with
    ``in_mm``, millimetres rounded as :func:`to_depth_mm` does (uint16)."""
    scale, offset, coeff, c1, c0 = params[0], params[1], params[2], params[3], params[4]
    zmin, zmax, cos_max, dark_p, fly_p, jump = (
        params[5],
        params[6],
        params[7],
        params[8],
        params[9],
        params[10],
    )
    f_noise, f_quant, f_range, f_graze, f_dark, f_fly = (
        flags[0],
        flags[1],
        flags[2],
        flags[3],
        flags[4],
        flags[5],
    )
    height, width = depth.shape
    for v in range(start // width, height):
        for u in range(start % width if v == start // width else 0, width):
            if len(uni) - pos < 3:
                return v * width + u, pos
            z = depth[v, u]
            if not np.isfinite(z):
                out[v, u] = 0.0
                continue
            z = z * scale + offset
            if f_fly:
                # A pixel beside a big depth step mixes both sides (correlation window):
                # whether it flies and its mix are the pixel's two uniforms, drawn at
                # its first step.
                fly, w = -1.0, 0.0
                for dv, du in ((0, 1), (1, 0)):
                    vv, uu = v + dv, u + du
                    if vv < height and uu < width:
                        nb = depth[vv, uu]
                        if np.isfinite(nb):
                            nb = nb * scale + offset
                            if abs(nb - z) > jump:
                                if fly < 0.0:
                                    fly, w = uni[pos], uni[pos + 1]
                                    pos += 2
                                if fly < fly_p:
                                    z = w * z + (1.0 - w) * nb
            if f_range and (z < 0.9 * zmin or z > 1.1 * zmax):
                out[v, u] = 0.0  # far outside the range whatever the noise: skip the rest
                continue
            if f_noise:
                z += gauss[v, u] * coeff * z * z
            if f_quant and z > 0.0:
                d = np.rint((1.0 / z - c0) / c1)
                d = min(max(d, 0.0), 2046.0)
                z = 1.0 / (c1 * d + c0)
            drop = False
            if f_range and (z < zmin or z > zmax):
                drop = True
            if f_graze and cosi[v, u] < cos_max:
                drop = True
            if f_dark:
                m = material[v, u]
                if 0 <= m < dark.shape[0] and dark[m]:
                    drop = drop or uni[pos] < dark_p
                    pos += 1
            z = 0.0 if drop or z <= 0.0 else z
            if in_mm:
                out[v, u] = min(np.rint(z * 1000.0), 65535.0)
            else:
                out[v, u] = z
    return -1, pos


def apply_depth_effects(
    buf: Buffers,
    effects: DepthEffects,
    rng: np.random.Generator,
    pool: NoisePool | None = None,
) -> Array:
    """Measured depth in metres from perfect buffers (0 = no data), float64 (H, W).

    One compiled pass over the image; its random numbers are drawn from ``rng``
    in bulk (numpy's ziggurat is faster than per-pixel draws), so the run stays
    repeatable: a normal for every pixel beforehand (or a window of ``pool``), and
    uniforms in chunks, taken in pixel order only by the pixels that use them (those
    on a depth step, those of a dark material), instead of three for every pixel.
    """
    return _run_effects(buf, effects, rng, pool, np.empty_like(buf.depth_m))


def measured_depth_mm(
    buf: Buffers,
    effects: DepthEffects,
    rng: np.random.Generator,
    pool: NoisePool | None = None,
) -> NDArray[np.uint16]:
    """:func:`apply_depth_effects` then :func:`to_depth_mm`, in the same one pass: the
    uint16 millimetre image the bus carries."""
    return _run_effects(buf, effects, rng, pool, np.empty(buf.depth_m.shape, np.uint16))


def _run_effects(
    buf: Buffers,
    effects: DepthEffects,
    rng: np.random.Generator,
    pool: NoisePool | None,
    out: _Out,
) -> _Out:
    e: DepthEffects = effects
    dark = np.zeros(max((*e.dark_materials, 0)) + 1, dtype=np.bool_)
    dark[list(e.dark_materials)] = True
    params = np.array(
        [
            e.scale,
            e.offset_m,
            e.noise_coeff_per_m,
            e.disparity_c1,
            e.disparity_c0,
            e.range_min_m,
            e.range_max_m,
            float(np.cos(np.deg2rad(e.max_incidence_deg))),
            e.dark_dropout_prob,
            e.flying_prob,
            e.edge_jump_m,
        ]
    )
    flags = np.array(
        [
            e.noise,
            e.quantize,
            e.range_limits,
            e.grazing_dropout,
            e.dark_dropout and bool(e.dark_materials),
            e.flying_pixels,
        ]
    )
    shape = buf.depth_m.shape
    if not e.noise:
        gauss = np.zeros((1, 1), np.float32)
    elif pool is not None:
        gauss = pool.field(shape, rng)
    else:
        gauss = rng.standard_normal(shape, dtype=np.float32)
    needs_uniform = e.flying_pixels or (e.dark_dropout and bool(e.dark_materials))
    if not needs_uniform:
        flags[4] = flags[5] = False
    uni = rng.random(_UNIFORM_CHUNK, dtype=np.float32) if needs_uniform else np.ones(3, np.float32)
    start, pos = 0, 0
    while True:
        start, pos = _effects_kernel(
            buf.depth_m,
            buf.cos_incidence,
            buf.material,
            dark,
            params,
            flags,
            gauss,
            uni,
            pos,
            start,
            out,
            out.dtype == np.uint16,
        )
        if start < 0:
            return out
        uni = np.concatenate([uni[pos:], rng.random(_UNIFORM_CHUNK, dtype=np.float32)])
        pos = 0


def to_depth_mm(z_m: Array) -> NDArray[np.uint16]:
    """Metres -> the uint16 millimetre image the bus carries (0 = no data)."""
    return np.clip(np.rint(z_m * 1000.0), 0, 65535).astype(np.uint16)
