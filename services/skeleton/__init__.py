"""The skeleton tracker service: depth frames in, skeletons and gestures out (the
tracker itself is :mod:`perception.skeleton`)."""

from services.skeleton.node import SkeletonNode, SkeletonServiceSettings, skeletons_message

__all__ = ["SkeletonNode", "SkeletonServiceSettings", "skeletons_message"]
