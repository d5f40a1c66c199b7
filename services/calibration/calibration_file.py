"""Versioned calibration files: the format lives in :mod:`bus.calibration_file`."""

from __future__ import annotations

from bus.calibration_file import SCHEMA, read_calibration, write_calibration

__all__ = ["SCHEMA", "read_calibration", "write_calibration"]
