"""Fault injection, fuzzed inputs and damaged files: the cell fails closed and says why."""
