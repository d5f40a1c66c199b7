"""The host's zenoh router as a service: the session itself routes; the node only beats."""

from __future__ import annotations

import msgspec

from services.runtime.node import Node

__all__ = ["RouterNode", "RouterSettings"]


class RouterSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<router>]`` has no settings of its own: endpoints are in ``[hosts.router]``."""


class RouterNode(Node):
    """Keeps the router session open and publishes its heartbeat."""
