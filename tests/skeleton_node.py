"""A skeleton node of the evaluation camera on a bus, for the node tests."""

from __future__ import annotations

from pathlib import Path

from bus import BaseBus
from services.runtime import ServiceContext
from services.skeleton.evaluate import CAMERA
from services.skeleton.node import SkeletonNode, SkeletonServiceSettings

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def skeleton_node(bus: BaseBus, heartbeat_period_s: float = 0.5) -> SkeletonNode:
    """The node of camera ``cam0`` (the simulator's evaluation camera) on ``bus``."""
    ctx = ServiceContext(
        cell_id="t",
        instance="skeleton",
        kind="skeleton",
        host="h",
        settings=SkeletonServiceSettings(camera=CAMERA),
        heartbeat_period_s=heartbeat_period_s,
        config_dir=CONFIGS,
    )
    return SkeletonNode(ctx, bus)
