"""Tests of services/: the nodes, the runtime, the launcher and the cell config."""
