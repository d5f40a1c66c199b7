"""The calibration service: runs a calibration procedure on the live cell
(docs/calibration.md; the maths is :mod:`sensors.calibration`)."""

from services.calibration.node import CalibrationNode, CalibrationSettings

__all__ = ["CalibrationNode", "CalibrationSettings"]
