"""Tests of sim/: the cell simulator."""
