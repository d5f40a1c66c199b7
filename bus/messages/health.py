"""Health messages: each service's heartbeat and the cell's health summary."""

from __future__ import annotations

from typing import ClassVar, Literal

import msgspec

from bus.messages.base import Message, NonNegInt

__all__ = ["HealthSummary", "Heartbeat", "ServiceHealth"]


class Heartbeat(Message, frozen=True, kw_only=True):
    """Published by every service at a fixed rate on ``health/<instance>``.

    Attributes:
        service: Instance name (``[services.<instance>]`` in the cell config).
        kind: Service kind (e.g. ``recorder``).
        host: Host name from the cell config.
        pid: OS process id.
        seq: Heartbeat counter since the process started.
        uptime_s: Seconds since the process started.
        period_s: The heartbeat period; a monitor calls the service dead after
            a few missed periods.
        status: ``starting`` (running, not ready yet: compiled kernels loading, first
            inputs not yet through its core), ``ok``, ``degraded`` (running but an input
            is missing or bad) or ``stopping``. Only ``ok`` counts as healthy.
        detail: Human-readable reason for a non-ok status.
        rejected: Payloads dropped per key because they failed to decode.
        dropped_stale: Messages dropped per key because a fresher one arrived
            before the service could handle it (``<key> [<lane>]`` for a lane of a key:
            the safety supervisor's skeletons, one lane per source).
        cpu_s: CPU seconds (user + system, every thread) the process has used since
            it started; a monitor's CPU share is its difference over the uptime's.
        rss_bytes: The process's resident set size now, bytes (0 where unknown). It
            counts a shared library's pages in every process that maps them.
        pss_bytes: Its proportional set size, bytes (0 where unknown), read at most
            every 10 s: each shared page divided among the processes sharing it, so a
            cell's processes sum to the memory they take together.
        kernels_compiled: numba kernels the process compiled while running (each a
            cache miss the warm-up should have filled; 0 in a cell that was warmed up).
        counts: The service's own counters since it started, by name (the safety
            supervisor's ``implausible_skeleton_frames`` and ``..._joints``).
    """

    SCHEMA: ClassVar[str] = "hricell.Heartbeat"

    service: str
    kind: str
    host: str
    pid: NonNegInt
    seq: NonNegInt
    uptime_s: float
    period_s: float
    status: Literal["starting", "ok", "degraded", "stopping"] = "ok"
    detail: str = ""
    rejected: dict[str, NonNegInt] = msgspec.field(default_factory=dict)
    dropped_stale: dict[str, NonNegInt] = msgspec.field(default_factory=dict)
    cpu_s: float = 0.0
    rss_bytes: NonNegInt = 0
    pss_bytes: NonNegInt = 0
    kernels_compiled: NonNegInt = 0
    counts: dict[str, NonNegInt] = msgspec.field(default_factory=dict)


class ServiceHealth(msgspec.Struct, frozen=True, kw_only=True):
    """One service as the health monitor sees it.

    Attributes:
        service: Instance name.
        healthy: Heartbeat fresh and status ``ok``.
        status: Last status reported, or ``missing``/``stale``.
        age_s: Seconds since its last heartbeat (by the monitor's stamps).
        restarts: Times a new process id was seen for this service.
        rejected_total: Sum of its rejected-payload counters.
    """

    service: str
    healthy: bool
    status: str
    age_s: float
    restarts: NonNegInt = 0
    rejected_total: NonNegInt = 0


class HealthSummary(Message, frozen=True, kw_only=True):
    """The health monitor's view of the whole cell (``monitor/health``)."""

    SCHEMA: ClassVar[str] = "hricell.HealthSummary"

    services: tuple[ServiceHealth, ...]
    all_healthy: bool
