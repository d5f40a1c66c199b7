"""Distance zones, the simpler mode: a stop distance and a slow band.

The stop distance also applies in ``ssm`` mode: at or below it the robot stops
whatever the protective distance says.
"""

from __future__ import annotations

from safety.config import ZonesConfig

__all__ = ["zone_override"]


def zone_override(separation_m: float, zones: ZonesConfig) -> float:
    """The zone mode's override at a separation.

    Args:
        separation_m: Minimum human-robot separation, metres.
        zones: Stop distance, slow band and slow scale.

    Returns:
        0 at or inside the stop distance (or for a NaN separation), ``slow_scale``
        inside the slow band, 1 outside it.
    """
    if not separation_m > zones.stop_distance_m:
        return 0.0
    if separation_m < zones.slow_distance_m:
        return zones.slow_scale
    return 1.0
