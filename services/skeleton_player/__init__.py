"""The recorded-skeleton player service."""

from services.skeleton_player.core import SkeletonPlayerCore, SkeletonPlayerSettings

__all__ = ["SkeletonPlayerCore", "SkeletonPlayerSettings"]
