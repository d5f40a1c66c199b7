"""Tests of diagnosis/: sim-vs-real diagnosis of tables and MCAP recordings."""
