"""Kinematics errors: each says which target or configuration and why."""

from __future__ import annotations

from bus.errors import HricellError

__all__ = [
    "ClosedFormNotApplicableError",
    "DegeneratePointsError",
    "JointLimitError",
    "KinematicsError",
    "SingularityError",
    "UnreachableError",
]


class KinematicsError(HricellError):
    """Root of kinematics errors."""


class UnreachableError(KinematicsError):
    """No joint configuration reaches the target.

    Args:
        reason: What makes it unreachable (with the distance and the reach).
    """

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(f"target unreachable: {reason}")


class JointLimitError(UnreachableError):
    """The target is reachable in principle but every solution violates a joint limit."""


class SingularityError(KinematicsError):
    """The target is at a singular configuration and the caller asked for a unique answer.

    Args:
        kind: ``wrist``, ``shoulder`` or ``elbow``.
        detail: The measured quantity and its threshold.
    """

    def __init__(self, kind: str, detail: str) -> None:
        self.kind = kind
        self.detail = detail
        super().__init__(f"{kind} singularity: {detail}")


class ClosedFormNotApplicableError(KinematicsError):
    """The DH table does not have the geometry the closed-form solver needs."""


class DegeneratePointsError(KinematicsError):
    """Three marker points are (nearly) coincident or collinear; no frame can be built."""
