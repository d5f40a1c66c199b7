"""Calibration errors: each names the problem and never hands back a matrix."""

from __future__ import annotations

from bus.errors import HricellError

__all__ = ["CalibrationError"]


class CalibrationError(HricellError):
    """A calibration could not be computed from its input.

    Args:
        problem: What is wrong with the input (too few points, degenerate, no board, ...).
    """

    def __init__(self, problem: str) -> None:
        self.problem = problem
        super().__init__(problem)
