"""Command-line tools of the sim-vs-real diagnosis (library: diagnosis/)."""
