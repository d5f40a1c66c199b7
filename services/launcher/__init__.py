"""The per-host launcher, its restart policy and its hung-service detection."""

from services.launcher.launcher import Child, Launcher, wait_for_endpoint
from services.launcher.liveness import Hung, Liveness
from services.launcher.restart import RestartDecision, RestartTracker

__all__ = [
    "Child",
    "Hung",
    "Launcher",
    "Liveness",
    "RestartDecision",
    "RestartTracker",
    "wait_for_endpoint",
]
