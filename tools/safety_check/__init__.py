"""``hricell safety-check``: the safety-rule test on recorded skeleton streams."""

from tools.safety_check.core import Checker, CheckResult, CheckSettings, run_check
from tools.safety_check.streams import Placement, SkeletonStream, load_skeleton_stream

__all__ = [
    "CheckResult",
    "CheckSettings",
    "Checker",
    "Placement",
    "SkeletonStream",
    "load_skeleton_stream",
    "run_check",
]
