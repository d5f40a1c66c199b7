"""Calibration errors: each names the problem and never hands back a matrix.

The type lives in :mod:`bus.errors` so libraries and other services reading
calibration files share it.
"""

from __future__ import annotations

from bus.errors import CalibrationError

__all__ = ["CalibrationError"]
