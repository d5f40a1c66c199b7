"""The per-host launcher, its restart policy, its hung-service detection and the OS
users it runs services as."""

from services.launcher.launcher import Child, Launcher, wait_for_endpoint
from services.launcher.liveness import Hung, Liveness
from services.launcher.restart import RestartDecision, RestartTracker
from services.launcher.run_as import RunAs, check_keys, check_run_as, resolve_users, share_cache

__all__ = [
    "Child",
    "Hung",
    "Launcher",
    "Liveness",
    "RestartDecision",
    "RestartTracker",
    "RunAs",
    "check_keys",
    "check_run_as",
    "resolve_users",
    "share_cache",
    "wait_for_endpoint",
]
