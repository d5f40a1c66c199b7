"""Tests of tools/: the command line, the demo, the benches, warm-up and install."""
