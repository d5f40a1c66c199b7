"""Tests of sensors/: calibration fits, the depth error model, skeleton recordings."""
