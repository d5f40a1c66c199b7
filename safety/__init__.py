"""Safety core: speed and separation monitoring (ISO/TS 15066), pure and I/O-free.

``SafetyCore`` takes skeletons, joint states and ticks and returns the speed override;
the supervisor service (coming) wraps it. See docs/safety.md.
"""

from safety.braking import (
    BrakingTable,
    braking_points_for_controller,
    worst_point_speeds_m_per_rad,
)
from safety.config import (
    BrakingPoint,
    FreshnessConfig,
    HysteresisConfig,
    SafetyConfig,
    SsmConfig,
    ZonesConfig,
    check_safety_config,
    load_safety_config,
)
from safety.core import SafetyCore, SafetyStatus
from safety.errors import SafetyInputError
from safety.hysteresis import OverrideLimiter
from safety.pairs import ArmMotion, PairParams, PairsResult, evaluate_pairs
from safety.separation import largest_safe_override, protective_distance_m, protective_terms
from safety.skeleton_capsules import BodyCapsules, capsules_from_skeletons
from safety.skeleton_sources import SkeletonSources, merge_bodies
from safety.zones import zone_override

__all__ = [
    "ArmMotion",
    "BodyCapsules",
    "BrakingPoint",
    "BrakingTable",
    "FreshnessConfig",
    "HysteresisConfig",
    "OverrideLimiter",
    "PairParams",
    "PairsResult",
    "SafetyConfig",
    "SafetyCore",
    "SafetyInputError",
    "SafetyStatus",
    "SkeletonSources",
    "SsmConfig",
    "ZonesConfig",
    "braking_points_for_controller",
    "capsules_from_skeletons",
    "check_safety_config",
    "evaluate_pairs",
    "largest_safe_override",
    "load_safety_config",
    "merge_bodies",
    "protective_distance_m",
    "protective_terms",
    "worst_point_speeds_m_per_rad",
    "zone_override",
]
