"""Tests of safety/: the safety core, its config, geometry, separation and sources."""
