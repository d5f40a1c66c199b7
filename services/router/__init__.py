"""The per-host zenoh router service."""

from services.router.node import RouterNode, RouterSettings

__all__ = ["RouterNode", "RouterSettings"]
