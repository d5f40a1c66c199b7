"""The project's exception hierarchy.

Every error raised on purpose by hricell derives from :class:`HricellError` and
carries the offending values, so callers can both print a clear message and
inspect what went wrong.
"""

from __future__ import annotations

__all__ = [
    "BusError",
    "CalibrationError",
    "ConfigError",
    "DecodeError",
    "HricellError",
    "RecordingError",
]


class HricellError(Exception):
    """Root of every deliberate hricell error."""


class ConfigError(HricellError):
    """A configuration file has a missing, wrong-typed or out-of-range field.

    Args:
        file: Path of the configuration file (or ``<memory>``).
        field: Dotted path of the offending field, e.g. ``hosts[0].name``.
        problem: What is wrong and what is allowed.
    """

    def __init__(self, file: str, field: str, problem: str) -> None:
        self.file = file
        self.field = field
        self.problem = problem
        where = f"{file}:{field}" if field else file
        super().__init__(f"{where}: {problem}")


class DecodeError(HricellError):
    """A bus payload could not be decoded or failed validation.

    Args:
        key: The key expression the payload arrived on.
        reason: Why it was rejected (the decoder's message, with the field path).
    """

    def __init__(self, key: str, reason: str) -> None:
        self.key = key
        self.reason = reason
        super().__init__(f"{key}: {reason}")


class BusError(HricellError):
    """The bus could not be opened or used (bad endpoint, closed session)."""


class RecordingError(HricellError):
    """An MCAP recording is missing, damaged or not in the documented format.

    Args:
        path: The recording's file path.
        problem: What is wrong.
    """

    def __init__(self, path: str, problem: str) -> None:
        self.path = path
        self.problem = problem
        super().__init__(f"{path}: {problem}")


class CalibrationError(HricellError):
    """A calibration could not be computed from its input, or a calibration file is bad.

    Args:
        problem: What is wrong (too few points, degenerate, no board, ``file:field: ...``).
    """

    def __init__(self, problem: str) -> None:
        self.problem = problem
        super().__init__(problem)
