"""Tests of perception/: the skeleton and arm tracker cores and their kernels."""
