"""Errors of certificate generation."""

from __future__ import annotations

from bus.errors import HricellError

__all__ = ["CertError"]


class CertError(HricellError):
    """A cell's certificates cannot be made or read (wrong CA, unreadable file, expiry).

    Args:
        source: The file (or CA) concerned.
        problem: What is wrong with it.
    """

    def __init__(self, source: str, problem: str) -> None:
        self.source = source
        self.problem = problem
        super().__init__(f"{source}: {problem}")
