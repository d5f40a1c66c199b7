"""The per-host launcher and its restart policy."""

from services.launcher.launcher import Child, Launcher, wait_for_endpoint
from services.launcher.restart import RestartDecision, RestartTracker

__all__ = ["Child", "Launcher", "RestartDecision", "RestartTracker", "wait_for_endpoint"]
