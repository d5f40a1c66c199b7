"""Closed-form inverse kinematics of 6R arms with a spherical wrist (all 8 branches).

Applies to standard-DH tables of the LR Mate / OPW family: joint 1 vertical with
``cos(alpha1) = 0``, joints 2 and 3 parallel (``alpha2 = 0``, ``d2 = d3 = 0``),
``cos(alpha3) = 0``, and a spherical wrist (``a4 = a5 = d5 = 0``,
``cos(alpha4) = cos(alpha5) = 0``, ``a6 = 0``); any offsets ``d1, a1, a2, a3,
d4, d6``, any theta offsets, either sign of each alpha. Other tables raise
:class:`ClosedFormNotApplicableError` and use :mod:`kinematics.ik_numeric`.

The branch arithmetic is one compiled function (numba): a solve is a few
hundred flops, which interpreted Python makes ~30 us and compiled code well
under one; the class around it validates the table, wraps angles into the joint
limits and turns flags into messages.

Derivation (DH angles ``t_i = q_i + offset_i``; ``s_i = sin(alpha_i)``):
  wrist centre ``w = o6 - d6 * z5``; joint 1 keeps ``w`` in the plane of joints
  2-3: ``s1 (sin t1 wx - cos t1 wy) = 0`` so ``t1 = atan2(wy, wx) + {0, pi}``;
  in frame 1, ``w1 = a2 e(t2) + k e(t2 + t3 + phi)`` with ``(a3, -d4 s3) = k e(phi)``,
  so ``cos(t3 + phi) = (|w1|^2 - a2^2 - k^2) / (2 a2 k)`` (elbow up/down);
  the wrist ``M = R03^T R06 Rx(alpha6)^T = Rz(t4) Rx(alpha4) Rz(t5) Rx(alpha5) Rz(t6)``
  gives ``cos t5 = -M22 / (s4 s5)``, ``t4 = atan2(M12, M02)`` and
  ``t6 = atan2(-M21, M20)`` scaled by ``1 / (s5 sin t5)`` and ``1 / (s4 sin t5)`` (flip).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from kinematics.errors import (
    ClosedFormNotApplicableError,
    JointLimitError,
    SingularityError,
    UnreachableError,
)
from kinematics.jit import njit
from kinematics.robot_config import RobotConfig
from kinematics.transforms import invert_transform

__all__ = ["SHOULDER_SINGULAR_M", "WRIST_SINGULAR", "ClosedFormIK", "IKSolution"]

Array = NDArray[np.float64]
_GEOM_TOL = 1e-9
#: |sin(t5)| below this is a wrist singularity (joints 4 and 6 aligned).
WRIST_SINGULAR = 1e-7
#: Wrist centre this close to the joint-1 axis is a shoulder singularity (m).
SHOULDER_SINGULAR_M = 1e-7

# Flags of a branch.
_WRIST = 1
_SHOULDER = 2


class IKSolution(NamedTuple):
    """One IK branch.

    Attributes:
        q: Joint angles, rad (the 2*pi-equivalent nearest the reference, within limits).
        branch: ``(shoulder, elbow, wrist)`` flags, each 0 or 1.
        singular: "" or which singularity the branch sits on, and how it was resolved.
        distance_rad: Largest joint change from the reference.
    """

    q: Array
    branch: tuple[int, int, int]
    singular: str
    distance_rad: float


@njit(cache=True)
def _wrap(q: float, ref: float, lo: float, hi: float) -> float:  # pragma: no cover - compiled
    """The 2*pi-equivalent of q nearest ref inside [lo, hi]; NaN if there is none."""
    two_pi = 2.0 * math.pi
    base: float = q + two_pi * float(np.round((ref - q) / two_pi))
    lo -= 1e-12
    hi += 1e-12
    if lo <= base <= hi:
        return base
    best = np.nan
    for k in (-1.0, 1.0, -2.0, 2.0):
        cand = base + k * two_pi
        if lo <= cand <= hi and (np.isnan(best) or abs(cand - ref) < abs(best - ref)):
            best = cand
    return best


@njit(cache=True)
def _rot_dh(t: float, sa: float) -> NDArray[np.float64]:  # pragma: no cover - compiled
    """Rz(t) Rx(alpha) for cos(alpha) = 0, sin(alpha) = sa."""
    c, s = math.cos(t), math.sin(t)
    out = np.zeros((3, 3))
    out[0, 0], out[0, 2] = c, s * sa
    out[1, 0], out[1, 2] = s, -c * sa
    out[2, 1] = sa
    return out


@njit(cache=True)
def _mtm(
    a: NDArray[np.float64], b: NDArray[np.float64], transpose_a: bool
) -> NDArray[np.float64]:  # pragma: no cover - compiled
    """``a^T b`` (or ``a b``) of 3x3 matrices, without BLAS."""
    out = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += (a[k, i] if transpose_a else a[i, k]) * b[k, j]
            out[i, j] = acc
    return out


@njit(cache=True)
def _solve_kernel(
    geom: NDArray[np.float64],
    t06: NDArray[np.float64],
    q_ref: NDArray[np.float64],
    lower: NDArray[np.float64],
    upper: NDArray[np.float64],
    q_out: NDArray[np.float64],
    info: NDArray[np.int64],
    dist_out: NDArray[np.float64],
) -> int:  # pragma: no cover - compiled
    """All branches; returns how many are within limits, or -1 if out of reach.

    ``geom`` = (d1, a1, s1, a2, s3, d4, s4, s5, d6, alpha6, k, phi, off1..off6);
    ``info[n]`` = (shoulder, elbow, wrist, flags).
    """
    d1, a1, sa1, a2, sa3 = geom[0], geom[1], geom[2], geom[3], geom[4]
    sa4, sa5, d6, alpha6, k, phi = geom[6], geom[7], geom[8], geom[9], geom[10], geom[11]
    off = geom[12:18]
    sa6, ca6 = math.sin(alpha6), math.cos(alpha6)
    # z5 = R06 Rx(alpha6)^T e_z; wrist centre w = o6 - d6 z5.
    wx = t06[0, 3] - d6 * (t06[0, 1] * sa6 + t06[0, 2] * ca6)
    wy = t06[1, 3] - d6 * (t06[1, 1] * sa6 + t06[1, 2] * ca6)
    wz = t06[2, 3] - d6 * (t06[2, 1] * sa6 + t06[2, 2] * ca6)
    # M06 = R06 Rx(-alpha6).
    m06 = np.empty((3, 3))
    for i in range(3):
        m06[i, 0] = t06[i, 0]
        m06[i, 1] = t06[i, 1] * ca6 + t06[i, 2] * sa6
        m06[i, 2] = -t06[i, 1] * sa6 + t06[i, 2] * ca6
    flags0 = 0
    if math.hypot(wx, wy) < 1e-7:
        t1_base = q_ref[0] + off[0]  # shoulder singular: keep q1
        flags0 = 2
    else:
        t1_base = math.atan2(wy, wx)
    n = 0
    reachable = False
    for shoulder in range(2):
        t1 = t1_base + math.pi * shoulder
        c1, s1 = math.cos(t1), math.sin(t1)
        x1 = c1 * wx + s1 * wy - a1
        y1 = sa1 * (wz - d1)
        d = (x1 * x1 + y1 * y1 - a2 * a2 - k * k) / (2.0 * a2 * k)
        if d > 1.0 + 1e-12 or d < -1.0 - 1e-12:
            continue
        reachable = True
        d = min(1.0, max(-1.0, d))
        gamma0 = math.acos(d)
        for elbow in range(2):
            if elbow == 1 and gamma0 < 1e-12:
                continue  # fully stretched: one elbow solution
            gamma = gamma0 if elbow == 0 else -gamma0
            t3 = gamma - phi
            t2 = math.atan2(y1, x1) - math.atan2(k * math.sin(gamma), a2 + k * math.cos(gamma))
            r03 = _mtm(_rot_dh(t1, sa1), _rot_dh(t2 + t3, sa3), False)
            m = _mtm(r03, m06, True)
            c5 = min(1.0, max(-1.0, -m[2, 2] / (sa4 * sa5)))
            s5abs = math.sqrt(max(0.0, 1.0 - c5 * c5))
            n_wrist = 1 if s5abs < 1e-7 else 2
            for wrist in range(n_wrist):
                flags = flags0
                if n_wrist == 1:
                    # Joints 4 and 6 aligned: keep q4, the rest of the rotation on joint 6.
                    t5 = 0.0 if c5 > 0 else math.pi
                    t4 = q_ref[3] + off[3]
                    rest = _mtm(_mtm(_rot_dh(t4, sa4), _rot_dh(t5, sa5), False), m, True)
                    t6 = math.atan2(rest[1, 0], rest[0, 0])
                    flags |= 1
                else:
                    sn = s5abs if wrist == 0 else -s5abs
                    t5 = math.atan2(sn, c5)
                    t4 = math.atan2(m[1, 2] / (sa5 * sn), m[0, 2] / (sa5 * sn))
                    t6 = math.atan2(-m[2, 1] / (sa4 * sn), m[2, 0] / (sa4 * sn))
                ts = (t1, t2, t3, t4, t5, t6)
                ok = True
                worst = 0.0
                for j in range(6):
                    w = _wrap(ts[j] - off[j], q_ref[j], lower[j], upper[j])
                    if np.isnan(w):
                        ok = False
                        break
                    q_out[n, j] = w
                    worst = max(worst, abs(w - q_ref[j]))
                if ok:
                    info[n, 0], info[n, 1], info[n, 2], info[n, 3] = shoulder, elbow, wrist, flags
                    dist_out[n] = worst
                    n += 1
    return n if reachable else -1


class ClosedFormIK:
    """Analytic IK for ``config`` (see the module docstring for the geometry it needs).

    Args:
        config: The robot; its DH table must have the required structure.

    Raises:
        ClosedFormNotApplicableError: Says which DH entry breaks the structure.
    """

    def __init__(self, config: RobotConfig) -> None:
        self.config = config
        j = config.joints
        if len(j) != 6:
            raise ClosedFormNotApplicableError(
                f"{config.name}: {len(j)} joints; the solver needs 6"
            )

        def near0(x: float) -> bool:
            return abs(x) <= _GEOM_TOL

        checks = [
            (near0(math.cos(j[0].alpha_rad)), "cos(alpha1) = 0"),
            (
                near0(math.sin(j[1].alpha_rad)) and math.cos(j[1].alpha_rad) > 0,
                "alpha2 = 0 (joints 2 and 3 parallel)",
            ),
            (near0(j[1].d_m) and near0(j[2].d_m), "d2 = d3 = 0"),
            (near0(math.cos(j[2].alpha_rad)), "cos(alpha3) = 0"),
            (
                near0(j[3].a_m) and near0(j[4].a_m) and near0(j[4].d_m),
                "a4 = a5 = d5 = 0 (spherical wrist)",
            ),
            (
                near0(math.cos(j[3].alpha_rad)) and near0(math.cos(j[4].alpha_rad)),
                "cos(alpha4) = cos(alpha5) = 0",
            ),
            (near0(j[5].a_m), "a6 = 0"),
            (j[1].a_m > _GEOM_TOL, "a2 > 0"),
        ]
        for ok, what in checks:
            if not ok:
                raise ClosedFormNotApplicableError(f"{config.name}: DH table violates {what}")
        a3, s3, d4 = j[2].a_m, math.sin(j[2].alpha_rad), j[3].d_m
        k = math.hypot(a3, -d4 * s3)
        self._geom = np.array(
            [
                j[0].d_m,
                j[0].a_m,
                math.sin(j[0].alpha_rad),
                j[1].a_m,
                s3,
                d4,
                math.sin(j[3].alpha_rad),
                math.sin(j[4].alpha_rad),
                j[5].d_m,
                j[5].alpha_rad,
                k,
                math.atan2(-d4 * s3, a3),
                *(x.theta_offset_rad for x in j),
            ]
        )
        self.lower = np.array([x.lower_rad for x in j])
        self.upper = np.array([x.upper_rad for x in j])
        self.tool_T_dh6 = invert_transform(config.flange.matrix() @ config.tool.matrix())
        self.reach_max = j[1].a_m + k
        self.reach_min = abs(j[1].a_m - k)
        self._q = np.empty((8, 6))
        self._info = np.empty((8, 4), dtype=np.int64)
        self._dist = np.empty(8)

    def _run(self, base_T_tool: Array, q_ref: Array) -> int:
        t06 = np.ascontiguousarray(base_T_tool @ self.tool_T_dh6)
        q = np.ascontiguousarray(q_ref, dtype=np.float64)
        n = int(
            _solve_kernel(
                self._geom, t06, q, self.lower, self.upper, self._q, self._info, self._dist
            )
        )
        if n < 0:
            wc = t06[:3, 3] - self._geom[8] * t06[:3, 2]
            raise UnreachableError(
                f"wrist centre at ({wc[0]:.4f}, {wc[1]:.4f}, {wc[2]:.4f}) m is outside the "
                f"arm's reach ({self.reach_min:.4f}-{self.reach_max:.4f} m from joint 2)"
            )
        if n == 0:
            raise JointLimitError(
                "every IK branch violates a joint limit (limits "
                f"{np.round(self.lower, 3).tolist()} .. {np.round(self.upper, 3).tolist()} rad)"
            )
        return n

    def _solution(self, i: int) -> IKSolution:
        shoulder, elbow, wrist, flags = (int(v) for v in self._info[i])
        notes = []
        if flags & _SHOULDER:
            notes.append(
                f"shoulder: wrist centre within {SHOULDER_SINGULAR_M:g} m of the joint-1 axis; "
                "q1 kept at current"
            )
        if flags & _WRIST:
            notes.append(f"wrist: |sin(q5)| < {WRIST_SINGULAR:g}; q4 kept at current")
        return IKSolution(
            self._q[i].copy(), (shoulder, elbow, wrist), "; ".join(notes), float(self._dist[i])
        )

    def solve(self, base_T_tool: Array, q_ref: Array) -> list[IKSolution]:
        """Every branch reaching ``base_T_tool`` within the joint limits, nearest first.

        Args:
            base_T_tool: Target tool pose, 4x4, metres.
            q_ref: Current joints (rad): picks the 2*pi-equivalents and resolves
                singular joints (kept at their current value).

        Returns:
            Up to 8 solutions (shoulder x elbow x wrist).

        Raises:
            UnreachableError: The wrist centre is out of the arm's reach.
            JointLimitError: Reachable, but every branch violates a joint limit.
        """
        n = self._run(base_T_tool, q_ref)
        order = np.argsort(self._dist[:n], kind="stable")
        return [self._solution(int(i)) for i in order]

    def nearest(self, base_T_tool: Array, q_ref: Array, *, strict: bool = False) -> IKSolution:
        """The branch nearest ``q_ref`` (smallest largest joint change).

        Args:
            base_T_tool: Target tool pose.
            q_ref: Current joints.
            strict: Raise :class:`SingularityError` instead of resolving a singularity.
        """
        n = self._run(base_T_tool, q_ref)
        best = self._solution(int(np.argmin(self._dist[:n])))
        if strict and best.singular:
            kind, _, detail = best.singular.partition(":")
            raise SingularityError(kind, detail.strip())
        return best
