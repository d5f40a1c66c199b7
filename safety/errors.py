"""Errors of the safety core. Invalid *inputs* never raise out of the core's ``step``
(they stop the robot); these errors name them where the core reports a reason."""

from __future__ import annotations

from bus.errors import HricellError

__all__ = ["SafetyInputError"]


class SafetyInputError(HricellError):
    """An input message the safety core cannot use.

    Args:
        stream: ``skeletons`` or ``joint_state``.
        problem: What is wrong, with the offending values.
    """

    def __init__(self, stream: str, problem: str) -> None:
        self.stream = stream
        self.problem = problem
        super().__init__(f"{stream}: {problem}")
