"""The MCAP replay service."""

from services.replay.core import DEFAULT_EXCLUDE, ReplaySettings

__all__ = ["DEFAULT_EXCLUDE", "ReplaySettings"]
