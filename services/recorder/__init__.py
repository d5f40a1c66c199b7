"""The MCAP recorder service."""

from services.recorder.core import RecorderSettings

__all__ = ["RecorderSettings"]
