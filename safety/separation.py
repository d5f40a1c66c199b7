"""ISO/TS 15066 speed and separation monitoring for one human-robot pair: the
protective separation distance and the largest override that keeps a separation
above it.

    S_p = S_h + S_r + S_s + C + Z_d + Z_r                  (ISO/TS 15066, 5.5.4)
    S_h = v_h (T_r + T_s)  human approach while the robot reacts and stops
    S_r = v_r T_r          robot travel toward the human before it starts stopping
    S_s = min(D(phi), v_s T_s)   stopping distance: the braking table's worst-point
                           distance, or the pair's own speed bound times the stopping
                           time, whichever is smaller (both are upper bounds)

The override ``o`` (fraction of programmed speed) enters through the robot. At
override ``o`` its speed toward the human is ``v_r(o) = max(o v_ref, v_m)``, the bound
on its speed along the separation direction ``v_s(o) = max(o v_ref, v_a)`` and its
speed fraction ``phi(o) = max(o f, phi_m)``: ``v_ref`` bounds the speed along the
direction at override 1, ``f`` is the programs' speed fraction, and ``v_m`` (directed),
``v_a`` (absolute sum) and ``phi_m`` are the measured values, which the robot cannot
shed before it reacts. Between breakpoints (``o = v_m / v_ref``, ``v_a / v_ref``,
``phi_m / f`` and each table row ``phi_i / f``) ``T_s`` and ``D`` are affine in ``o``:
``S_p`` with ``S_s = D`` is affine and with ``S_s = v_s T_s`` quadratic. Both are
non-decreasing in ``o``, so the largest ``o`` with ``min(...) <= S`` is the larger of
the two largest ``o`` that satisfy each alone; each is found by evaluating the
breakpoints and solving the one piece that crosses ``S`` (a line or a quadratic).
See docs/safety.md for the derivation.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from bus.messages.safety import ProtectiveTerms
from kinematics.jit import njit
from safety.braking import BrakingTable, table_distance_m, table_time_s
from safety.config import SsmConfig

__all__ = ["largest_safe_override", "protective_distance_m", "protective_terms"]

Array = NDArray[np.float64]

#: Which stopping distance ``sp_total`` uses.
_MIN, _TABLE, _PRODUCT = 0, 1, 2


@njit(cache=True, inline="always")
def sp_terms(
    o: float,
    v_h: float,
    v_ref: float,
    v_m: float,
    v_a: float,
    phi_m: float,
    f: float,
    t_r: float,
    phis: Array,
    times_s: Array,
    dists_m: Array,
    which: int,
) -> tuple[float, float, float, float, float]:  # pragma: no cover - compiled
    """``(S_h, S_r, S_s, v_r, T_s)`` at override ``o`` (see the module docstring)."""
    v_r = max(o * v_ref, v_m)
    v_s = max(o * v_ref, v_a)
    phi = max(o * f, phi_m)
    t_s = table_time_s(phis, times_s, phi)
    if which == _TABLE:
        s_s = table_distance_m(phis, dists_m, phi)
    elif which == _PRODUCT:
        s_s = v_s * t_s
    else:
        s_s = min(table_distance_m(phis, dists_m, phi), v_s * t_s)
    return v_h * (t_r + t_s), v_r * t_r, s_s, v_r, t_s


@njit(cache=True, inline="always")
def sp_total(
    o: float,
    v_h: float,
    extra_m: float,
    v_ref: float,
    v_m: float,
    v_a: float,
    phi_m: float,
    f: float,
    t_r: float,
    phis: Array,
    times_s: Array,
    dists_m: Array,
    which: int,
) -> float:  # pragma: no cover - compiled
    """``S_p`` at override ``o``; ``extra_m = C + Z_d + Z_r``."""
    s_h, s_r, s_s, _, _ = sp_terms(
        o, v_h, v_ref, v_m, v_a, phi_m, f, t_r, phis, times_s, dists_m, which
    )
    return s_h + s_r + s_s + extra_m


@njit(cache=True)
def _crossing(
    lo: float, hi: float, s_lo: float, s_mid: float, s_hi: float, s: float
) -> float:  # pragma: no cover - compiled
    """Where a quadratic through (lo, s_lo), (mid, s_mid), (hi, s_hi), rising from
    ``s_lo <= s`` to ``s_hi > s``, reaches ``s``."""
    h = hi - lo
    # S(lo + x h) = A x^2 + B x + C on x in [0, 1].
    a = 2.0 * (s_hi - 2.0 * s_mid + s_lo)
    b = s_hi - s_lo - a
    c = s_lo - s
    x = -c / b if b > 0.0 else 1.0
    if abs(a) > 1e-12 * (abs(b) + abs(c) + 1e-300):
        disc = b * b - 4.0 * a * c
        disc = max(disc, 0.0)
        q = -0.5 * (b + math.copysign(math.sqrt(disc), b))
        r1 = q / a
        r2 = c / q if q != 0.0 else r1
        x = r1 if -1e-9 <= r1 <= 1.0 + 1e-9 else r2
    return lo + min(max(x, 0.0), 1.0) * h


@njit(cache=True, inline="always")
def _next_breakpoint(
    lo: float, v_ref: float, v_m: float, v_a: float, phi_m: float, f: float, phis: Array
) -> float:  # pragma: no cover - compiled
    """The smallest breakpoint above ``lo``: ``v_m / v_ref``, ``v_a / v_ref``,
    ``phi_m / f``, a table row ``phi_i / f``, or 1."""
    nxt = 1.0
    if v_ref > 0.0:
        for v in (v_m, v_a):
            b = v / v_ref
            if lo < b < nxt:
                nxt = b
    b = phi_m / f
    if lo < b < nxt:
        nxt = b
    for i in range(phis.shape[0]):  # increasing: the first above lo is the smallest
        b = phis[i] / f
        if b > lo:
            if b < nxt:
                nxt = b
            break
    return nxt


@njit(cache=True)
def _solve_one(
    s: float,
    v_h: float,
    extra_m: float,
    v_ref: float,
    v_m: float,
    v_a: float,
    phi_m: float,
    f: float,
    t_r: float,
    phis: Array,
    times_s: Array,
    dists_m: Array,
    which: int,
) -> float:  # pragma: no cover - compiled
    s0 = sp_total(0.0, v_h, extra_m, v_ref, v_m, v_a, phi_m, f, t_r, phis, times_s, dists_m, which)
    if not s0 <= s:  # also catches NaN
        return -1.0
    s1 = sp_total(1.0, v_h, extra_m, v_ref, v_m, v_a, phi_m, f, t_r, phis, times_s, dists_m, which)
    if s1 <= s:
        return 1.0
    # The breakpoints are walked upwards without a buffer (this runs for many pairs
    # a cycle; an array and a sort per call cost more than the pieces).
    lo, s_lo = 0.0, s0
    while lo < 1.0:
        hi = _next_breakpoint(lo, v_ref, v_m, v_a, phi_m, f, phis)
        s_hi = sp_total(
            hi, v_h, extra_m, v_ref, v_m, v_a, phi_m, f, t_r, phis, times_s, dists_m, which
        )
        if s_hi > s:
            if which == _TABLE:  # affine piece
                return float(lo + (s - s_lo) * (hi - lo) / (s_hi - s_lo))
            mid = 0.5 * (lo + hi)
            s_mid = sp_total(
                mid, v_h, extra_m, v_ref, v_m, v_a, phi_m, f, t_r, phis, times_s, dists_m, which
            )
            return _crossing(lo, hi, s_lo, s_mid, s_hi, s)
        lo, s_lo = hi, s_hi
    return lo


@njit(cache=True)
def solve_override(
    separation_m: float,
    v_h: float,
    extra_m: float,
    v_ref: float,
    v_m: float,
    v_a: float,
    phi_m: float,
    f: float,
    t_r: float,
    phis: Array,
    times_s: Array,
    dists_m: Array,
) -> float:  # pragma: no cover - compiled
    """Largest ``o`` in [0, 1] with ``S_p(o) <= separation_m``; -1 if none (stop)."""
    a = _solve_one(
        separation_m, v_h, extra_m, v_ref, v_m, v_a, phi_m, f, t_r, phis, times_s, dists_m, _TABLE
    )
    if a >= 1.0:
        return 1.0
    b = _solve_one(
        separation_m, v_h, extra_m, v_ref, v_m, v_a, phi_m, f, t_r, phis, times_s, dists_m, _PRODUCT
    )
    return max(a, b)


def protective_terms(
    override: float,
    *,
    human_speed_m_s: float,
    human_uncertainty_m: float,
    robot_reference_speed_m_s: float,
    robot_measured_speed_m_s: float = 0.0,
    robot_measured_speed_bound_m_s: float | None = None,
    measured_speed_fraction: float = 0.0,
    ssm: SsmConfig,
    braking: BrakingTable,
) -> ProtectiveTerms:
    """The S_p terms of one pair at ``override``.

    Args:
        override: Speed override in [0, 1].
        human_speed_m_s: ``v_h``, the human's speed toward the robot, m/s.
        human_uncertainty_m: ``Z_d`` along the separation direction, metres.
        robot_reference_speed_m_s: ``v_ref``, a bound on the robot's speed along the
            separation direction at override 1, m/s.
        robot_measured_speed_m_s: ``v_m``, its measured speed toward the human, m/s.
        robot_measured_speed_bound_m_s: ``v_a``, the measured joint speeds' bound on
            the speed along the direction (sum of absolute contributions), m/s;
            defaults to ``v_m``.
        measured_speed_fraction: ``phi_m``, its measured joint speeds over their limits.
        ssm: ``T_r``, ``C``, ``Z_r`` and the programs' speed fraction ``f``.
        braking: The braking table.

    Returns:
        The terms; ``.total_m`` is ``S_p`` in metres.
    """
    v_a = (
        robot_measured_speed_m_s
        if robot_measured_speed_bound_m_s is None
        else (robot_measured_speed_bound_m_s)
    )
    s_h, s_r, s_s, v_r, t_s = sp_terms(
        float(override),
        float(human_speed_m_s),
        float(robot_reference_speed_m_s),
        float(robot_measured_speed_m_s),
        float(v_a),
        float(measured_speed_fraction),
        float(ssm.max_program_speed_fraction),
        float(ssm.reaction_time_s),
        braking.phis,
        braking.times_s,
        braking.dists_m,
        _MIN,
    )
    return ProtectiveTerms(
        s_h_m=float(s_h),
        s_r_m=float(s_r),
        s_s_m=float(s_s),
        c_m=ssm.intrusion_distance_m,
        z_d_m=human_uncertainty_m,
        z_r_m=ssm.robot_position_uncertainty_m,
        v_h_m_s=float(human_speed_m_s),
        v_r_m_s=float(v_r),
        t_r_s=ssm.reaction_time_s,
        t_s_s=float(t_s),
    )


def protective_distance_m(
    override: float,
    *,
    human_speed_m_s: float,
    human_uncertainty_m: float,
    robot_reference_speed_m_s: float,
    robot_measured_speed_m_s: float = 0.0,
    robot_measured_speed_bound_m_s: float | None = None,
    measured_speed_fraction: float = 0.0,
    ssm: SsmConfig,
    braking: BrakingTable,
) -> float:
    """``S_p`` at ``override``, metres; arguments as :func:`protective_terms`."""
    return protective_terms(
        override,
        human_speed_m_s=human_speed_m_s,
        human_uncertainty_m=human_uncertainty_m,
        robot_reference_speed_m_s=robot_reference_speed_m_s,
        robot_measured_speed_m_s=robot_measured_speed_m_s,
        robot_measured_speed_bound_m_s=robot_measured_speed_bound_m_s,
        measured_speed_fraction=measured_speed_fraction,
        ssm=ssm,
        braking=braking,
    ).total_m


def largest_safe_override(
    separation_m: float,
    *,
    human_speed_m_s: float,
    human_uncertainty_m: float,
    robot_reference_speed_m_s: float,
    robot_measured_speed_m_s: float = 0.0,
    robot_measured_speed_bound_m_s: float | None = None,
    measured_speed_fraction: float = 0.0,
    ssm: SsmConfig,
    braking: BrakingTable,
) -> float | None:
    """The largest override in [0, 1] whose ``S_p`` does not exceed ``separation_m``.

    Args:
        separation_m: Current separation of the pair (surface to surface), metres.
        human_speed_m_s: ``v_h``, m/s.
        human_uncertainty_m: ``Z_d``, metres.
        robot_reference_speed_m_s: ``v_ref`` at override 1, m/s.
        robot_measured_speed_m_s: ``v_m``, m/s.
        robot_measured_speed_bound_m_s: ``v_a``, m/s (defaults to ``v_m``).
        measured_speed_fraction: ``phi_m``.
        ssm: Parameters.
        braking: The braking table.

    Returns:
        The override, or ``None`` if even the slowest attainable motion violates
        ``S_p`` (a protective stop).
    """
    v_a = (
        robot_measured_speed_m_s
        if robot_measured_speed_bound_m_s is None
        else (robot_measured_speed_bound_m_s)
    )
    extra = ssm.intrusion_distance_m + human_uncertainty_m + ssm.robot_position_uncertainty_m
    o = float(
        solve_override(
            float(separation_m),
            float(human_speed_m_s),
            float(extra),
            float(robot_reference_speed_m_s),
            float(robot_measured_speed_m_s),
            float(v_a),
            float(measured_speed_fraction),
            float(ssm.max_program_speed_fraction),
            float(ssm.reaction_time_s),
            braking.phis,
            braking.times_s,
            braking.dists_m,
        )
    )
    return None if o < 0.0 else o
