"""The service runtime: nodes, their loop, logging and process entry."""

from __future__ import annotations

from services.runtime.frame_guard import FrameGuard, FrameGuardSettings, FrameVerdict
from services.runtime.idle_worker import IdleWorker
from services.runtime.inbox import Inbox
from services.runtime.logs import JsonFormatter, setup_logging
from services.runtime.node import HeartbeatSource, Node, Outputs, Pacer, ServiceContext
from services.runtime.process import die_with_launcher, install_stop_handlers, run_service

__all__ = [
    "FrameGuard",
    "FrameGuardSettings",
    "FrameVerdict",
    "HeartbeatSource",
    "IdleWorker",
    "Inbox",
    "JsonFormatter",
    "Node",
    "Outputs",
    "Pacer",
    "ServiceContext",
    "die_with_launcher",
    "install_stop_handlers",
    "run_service",
    "setup_logging",
]
