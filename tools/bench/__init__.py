"""Benchmarks (``hricell bench``): each part measures figures beside a baseline in one run."""

from __future__ import annotations

import importlib

from tools.bench.framework import (
    BenchOptions,
    BenchReport,
    Goal,
    Metric,
    PartFn,
    machine_info,
    percentile,
)

__all__ = [
    "PARTS",
    "BenchOptions",
    "BenchReport",
    "Goal",
    "Metric",
    "PartFn",
    "load_part",
    "machine_info",
    "percentile",
]

#: Benchmark parts by name -> ``module:function``; later issues add theirs.
PARTS: dict[str, str] = {
    "bus": "tools.bench.bus_bench:run",
    "kinematics": "tools.bench.kinematics_bench:run",
    "sim": "tools.bench.sim_bench:run",
    "filters": "tools.bench.filters_bench:run",
    "arm_tracker": "tools.bench.arm_tracker_bench:run",
    "safety": "tools.bench.safety_bench:run",
    "skeleton": "tools.bench.skeleton_bench:run",
    "diagnosis": "tools.bench.diagnosis_bench:run",
    "pipeline": "tools.bench.pipeline_bench:run",
    "ros2_bridge": "tools.bench.ros2_bridge_bench:run",
}


def load_part(name: str) -> PartFn:
    """The run function of benchmark part ``name``."""
    module, _, fn = PARTS[name].partition(":")
    part: PartFn = getattr(importlib.import_module(module), fn)
    return part
