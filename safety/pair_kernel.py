"""Every body capsule against every robot capsule in one compiled pass: the surface
distance, the separation direction, each side's speed along it, the human's position
uncertainty along it, and the largest safe override of the pair; minimum over pairs.

Per pair (robot capsule closest point ``c_r``, body capsule closest point ``c_h``,
``u = (c_h - c_r) / |c_h - c_r|`` pointing from the robot to the human):

- robot speed bound at override 1: ``v_ref = f sum_i |(z_i x (c_r - o_i)) . u| vmax_i``
  over the joints that move the capsule (the Jacobian's linear rows along ``u``, each
  joint at its limit times the programs' fraction ``f``);
- measured robot speed: ``v_m = max(0, sum_i (z_i x (c_r - o_i)) . u qd_i)`` toward
  the human, and its bound ``v_a = sum_i |(z_i x (c_r - o_i)) . u qd_i|`` (for the
  stopping distance, as joints brake on their own); both ``v_ref`` if the joint state
  has no velocities;
- human speed toward the robot: the larger of ``-w . u`` over the capsule's two joints,
  plus ``human_accel_m_s2 (age + T_r)`` (the speed is as old as its frame, and the
  robot stops ``T_r`` later), at least ``min_human_speed_m_s``; a joint without a
  measured velocity gives
  ``default_human_speed_m_s``;
- ``Z_d``: the larger over the two joints of ``k sqrt(u^T Sigma u)``, or
  ``unknown_position_uncertainty_m`` without a covariance.

Surface points move along ``u`` exactly as the axis points do (a rotation adds only
speed perpendicular to ``u``), so the axis point stands for the surface.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from kinematics.capsules import _segments_kernel
from kinematics.jit import njit
from safety.separation import solve_override, sp_total

__all__ = [
    "N_PARAMS",
    "P_DEFAULT_HUMAN_SPEED",
    "P_INTRUSION_M",
    "P_MIN_HUMAN_SPEED",
    "P_PROGRAM_SPEED",
    "P_REACTION_S",
    "P_RESUME_MARGIN_M",
    "P_ROBOT_SIGMA_M",
    "P_SIGMAS",
    "P_SPEED_MARGIN",
    "P_UNKNOWN_SIGMA_M",
    "R_LIM_SEP",
    "R_MIN_SEP",
    "R_O",
    "R_O_MARGIN",
    "R_V_A",
    "R_V_H",
    "R_V_M",
    "R_V_REF",
    "R_Z_D",
    "pairs_kernel",
]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

#: The kernel's parameters by index (:meth:`safety.pairs.PairParams.as_array` fills them):
#: ``T_r`` (s), the programs' speed fraction ``f``, the default and minimum human speed
#: (m/s), the intrusion distance ``C`` (m), ``k`` sigmas, the unknown-position and the
#: robot-position uncertainty (m), the resume margin (m), and the human speed margin
#: for the skeleton's age (m/s, set each cycle).
(
    P_REACTION_S,
    P_PROGRAM_SPEED,
    P_DEFAULT_HUMAN_SPEED,
    P_MIN_HUMAN_SPEED,
    P_INTRUSION_M,
    P_SIGMAS,
    P_UNKNOWN_SIGMA_M,
    P_ROBOT_SIGMA_M,
    P_RESUME_MARGIN_M,
    P_SPEED_MARGIN,
) = range(10)
#: Length of the kernel's parameter array.
N_PARAMS = 10

#: Indices into the kernel's float results (``out_f``).
R_MIN_SEP, R_O, R_O_MARGIN, R_V_H, R_Z_D, R_V_REF, R_V_M, R_LIM_SEP, R_V_A = range(9)


# Inlined into the kernel: as a compiled call, its 15 array arguments would pay
# reference counting on every pair (docs/bench.md, "The safety step").
@njit(cache=True, inline="always")
def _pair_params(
    i: int,
    j: int,
    a0: Array,
    a1: Array,
    moved_by: IntArray,
    cross_a: Array,
    cross_b: Array,
    vmax: Array,
    qd: Array,
    qd_known: bool,
    b0: Array,
    b1: Array,
    ja: IntArray,
    jb: IntArray,
    jvel: Array,
    jvel_known: BoolArray,
    jcov: Array,
    jcov_known: BoolArray,
    s: float,
    t: float,
    params: Array,
) -> tuple[float, float, float, float, float]:  # pragma: no cover - compiled
    """``(v_h, Z_d, v_ref, v_m, v_a)`` of pair (i, j) at closest-point parameters s, t."""
    f, v_h_default, v_h_min = (
        params[P_PROGRAM_SPEED],
        params[P_DEFAULT_HUMAN_SPEED],
        params[P_MIN_HUMAN_SPEED],
    )
    k_sigma, z_unknown = params[P_SIGMAS], params[P_UNKNOWN_SIGMA_M]
    cr0 = a0[i, 0] + s * (a1[i, 0] - a0[i, 0])
    cr1 = a0[i, 1] + s * (a1[i, 1] - a0[i, 1])
    cr2 = a0[i, 2] + s * (a1[i, 2] - a0[i, 2])
    u0 = b0[j, 0] + t * (b1[j, 0] - b0[j, 0]) - cr0
    u1 = b0[j, 1] + t * (b1[j, 1] - b0[j, 1]) - cr1
    u2 = b0[j, 2] + t * (b1[j, 2] - b0[j, 2]) - cr2
    norm = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    if norm > 1e-9:
        u0, u1, u2 = u0 / norm, u1 / norm, u2 / norm
    else:  # axes touch: any direction will do, the separation is negative and stops
        u0, u1, u2 = 0.0, 0.0, 1.0
    v_ref, v_dir, v_abs = 0.0, 0.0, 0.0
    for q in range(moved_by[i]):
        # z_q x (c_r - o_q) = cross_a + s cross_b (precomputed per capsule and joint)
        jdu = (
            (cross_a[i, q, 0] + s * cross_b[i, q, 0]) * u0
            + (cross_a[i, q, 1] + s * cross_b[i, q, 1]) * u1
            + (cross_a[i, q, 2] + s * cross_b[i, q, 2]) * u2
        )
        v_ref += abs(jdu) * vmax[q]
        v_dir += jdu * qd[q]
        v_abs += abs(jdu * qd[q])
    v_ref *= f
    v_m = max(v_dir, 0.0) if qd_known else v_ref
    v_a = v_abs if qd_known else v_ref
    v_h, z_d = v_h_min, 0.0
    for end in range(2):
        jj = ja[j] if end == 0 else jb[j]
        if jvel_known[jj]:
            toward = -(jvel[jj, 0] * u0 + jvel[jj, 1] * u1 + jvel[jj, 2] * u2)
            v_h = max(v_h, toward + params[P_SPEED_MARGIN])
        else:
            v_h = max(v_h, v_h_default)
        if jcov_known[jj]:
            quad = (
                u0 * (jcov[jj, 0, 0] * u0 + jcov[jj, 0, 1] * u1 + jcov[jj, 0, 2] * u2)
                + u1 * (jcov[jj, 1, 0] * u0 + jcov[jj, 1, 1] * u1 + jcov[jj, 1, 2] * u2)
                + u2 * (jcov[jj, 2, 0] * u0 + jcov[jj, 2, 1] * u1 + jcov[jj, 2, 2] * u2)
            )
            z_d = max(z_d, k_sigma * math.sqrt(quad) if quad >= 0.0 else z_unknown)
        else:
            z_d = max(z_d, z_unknown)
    return v_h, z_d, v_ref, v_m, v_a


@njit(cache=True)
def pairs_kernel(
    a0: Array,
    a1: Array,
    ar: Array,
    moved_by: IntArray,
    axis_origin: Array,
    axis: Array,
    vmax: Array,
    qd: Array,
    qd_known: bool,
    phi_m: float,
    b0: Array,
    b1: Array,
    br: Array,
    ja: IntArray,
    jb: IntArray,
    jvel: Array,
    jvel_known: BoolArray,
    jcov: Array,
    jcov_known: BoolArray,
    params: Array,
    phis: Array,
    times_s: Array,
    dists_m: Array,
    out_f: Array,
    out_i: IntArray,
) -> None:  # pragma: no cover - compiled
    t_r, f, c_m, z_r, margin = (
        params[P_REACTION_S],
        params[P_PROGRAM_SPEED],
        params[P_INTRUSION_M],
        params[P_ROBOT_SIGMA_M],
        params[P_RESUME_MARGIN_M],
    )
    n, m = a0.shape[0], b0.shape[0]
    dist = np.empty((n, m))
    s_arr = np.empty((n, m))
    t_arr = np.empty((n, m))
    _segments_kernel(a0, a1, b0, b1, dist, s_arr, t_arr)
    min_sep, ci, cj = np.inf, 0, 0
    for i in range(n):
        for j in range(m):
            sep = dist[i, j] - ar[i] - br[j]
            if sep < min_sep:
                min_sep, ci, cj = sep, i, j
    # The closest pair first: its override is usually the smallest, and any other pair
    # is solved only if S_p at the best override so far exceeds its separation (its
    # own override is then lower; S_p is non-decreasing in the override).
    best = (0.0, 0.0, 0.0, 0.0, 0.0)
    best_o, best_sep, li, lj = 2.0, np.inf, ci, cj
    # Per robot capsule, an upper bound of S_p over all body capsules at a given
    # override: robot speeds from each end's distance to the joint axes (any
    # direction), the fastest and least certain joint of anyone. A pair at least this far
    # apart cannot limit, and is skipped without its exact terms.
    v_h_max, z_d_max = params[P_MIN_HUMAN_SPEED], 0.0
    for jj in range(jvel.shape[0]):
        if jvel_known[jj]:
            speed = math.sqrt(jvel[jj, 0] ** 2 + jvel[jj, 1] ** 2 + jvel[jj, 2] ** 2)
            v_h_max = max(v_h_max, speed + params[P_SPEED_MARGIN])
        else:
            v_h_max = max(v_h_max, params[P_DEFAULT_HUMAN_SPEED])
        if jcov_known[jj]:
            tr = jcov[jj, 0, 0] + jcov[jj, 1, 1] + jcov[jj, 2, 2]
            z_d_max = max(z_d_max, params[P_SIGMAS] * math.sqrt(max(tr, 0.0)))
        else:
            z_d_max = max(z_d_max, params[P_UNKNOWN_SIGMA_M])
    v_ref_ub = np.zeros(n)
    v_a_ub = np.zeros(n)
    nq = axis.shape[0]
    cross_a = np.zeros((n, nq, 3))
    cross_b = np.zeros((n, nq, 3))
    for i in range(n):
        for q in range(moved_by[i]):
            zx, zy, zz = axis[q, 0], axis[q, 1], axis[q, 2]
            rx = a0[i, 0] - axis_origin[q, 0]
            ry = a0[i, 1] - axis_origin[q, 1]
            rz = a0[i, 2] - axis_origin[q, 2]
            cross_a[i, q, 0], cross_a[i, q, 1], cross_a[i, q, 2] = (
                zy * rz - zz * ry,
                zz * rx - zx * rz,
                zx * ry - zy * rx,
            )
            dx, dy, dz = a1[i, 0] - a0[i, 0], a1[i, 1] - a0[i, 1], a1[i, 2] - a0[i, 2]
            cross_b[i, q, 0], cross_b[i, q, 1], cross_b[i, q, 2] = (
                zy * dz - zz * dy,
                zz * dx - zx * dz,
                zx * dy - zy * dx,
            )
            # Distance to the axis is convex along a segment: largest at an end.
            r = 0.0
            zx, zy, zz = axis[q, 0], axis[q, 1], axis[q, 2]
            for end in range(2):
                e = a0 if end == 0 else a1
                dx = e[i, 0] - axis_origin[q, 0]
                dy = e[i, 1] - axis_origin[q, 1]
                dz = e[i, 2] - axis_origin[q, 2]
                cx, cy, cz = zy * dz - zz * dy, zz * dx - zx * dz, zx * dy - zy * dx
                r = max(r, math.sqrt(cx * cx + cy * cy + cz * cz))
            v_ref_ub[i] += r * vmax[q]
            v_a_ub[i] += r * abs(qd[q])
        v_ref_ub[i] *= f
        if not qd_known:
            v_a_ub[i] = v_ref_ub[i]
    skip_from = np.full(n, np.inf)
    for k in range(n * m + 1):
        if k == 0:
            i, j = ci, cj
        else:
            i, j = (k - 1) // m, (k - 1) % m
            if i == ci and j == cj:
                continue
            if best_o < 0.0:
                break  # a stop already; nothing is lower
            if dist[i, j] - ar[i] - br[j] >= skip_from[i]:
                continue
        sep = dist[i, j] - ar[i] - br[j]
        p = _pair_params(
            i, j, a0, a1, moved_by, cross_a, cross_b, vmax, qd, qd_known, b0, b1,
            ja, jb, jvel, jvel_known, jcov, jcov_known, s_arr[i, j], t_arr[i, j], params,
        )  # fmt: skip
        v_h, z_d, v_ref, v_m, v_a = p
        extra = c_m + z_d + z_r
        if k > 0:
            s_best = sp_total(
                best_o, v_h, extra, v_ref, v_m, v_a, phi_m, f, t_r, phis, times_s, dists_m, 0
            )
            if s_best <= sep:
                continue
        o = solve_override(sep, v_h, extra, v_ref, v_m, v_a, phi_m, f, t_r, phis, times_s, dists_m)
        if o < best_o or (o == best_o and sep < best_sep):
            best_o, best_sep, li, lj, best = o, sep, i, j, p
        if k == 0 and best_o >= 0.0:
            # Bounds at the first override stay valid as it only falls from here.
            for ii in range(n):
                skip_from[ii] = sp_total(
                    best_o,
                    v_h_max,
                    c_m + z_d_max + z_r,
                    v_ref_ub[ii],
                    v_a_ub[ii],
                    v_a_ub[ii],
                    phi_m,
                    f,
                    t_r,
                    phis,
                    times_s,
                    dists_m,
                    0,
                )
    v_h, z_d, v_ref, v_m, v_a = best
    # The resume margin is taken off the limiting pair only: it shapes hysteresis, while
    # the override itself is bounded by every pair above.
    om = solve_override(
        best_sep - margin,
        v_h,
        c_m + z_d + z_r,
        v_ref,
        v_m,
        v_a,
        phi_m,
        f,
        t_r,
        phis,
        times_s,
        dists_m,
    )
    out_i[0], out_i[1], out_i[2], out_i[3] = ci, cj, li, lj
    out_f[R_MIN_SEP], out_f[R_O], out_f[R_O_MARGIN], out_f[R_LIM_SEP] = (
        min_sep,
        best_o,
        om,
        best_sep,
    )
    out_f[R_V_H], out_f[R_Z_D], out_f[R_V_REF], out_f[R_V_M], out_f[R_V_A] = (
        v_h,
        z_d,
        v_ref,
        v_m,
        v_a,
    )
