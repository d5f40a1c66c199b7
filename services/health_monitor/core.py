"""Health monitor core: which services are alive, from their heartbeats."""

from __future__ import annotations

from typing import Annotated

import msgspec

from bus.messages import HealthSummary, Heartbeat, ServiceHealth

__all__ = ["HealthMonitorCore", "HealthMonitorSettings"]


class HealthMonitorSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<health_monitor>]``.

    Attributes:
        expect: Services that must be present; missing ones count as unhealthy.
        stale_after_periods: A service whose heartbeat is older than this many
            of its own periods is stale.
        publish_period_s: How often ``monitor/health`` is published.
    """

    expect: tuple[str, ...] = ()
    stale_after_periods: Annotated[float, msgspec.Meta(ge=1.0)] = 3.0
    publish_period_s: Annotated[float, msgspec.Meta(gt=0.0)] = 1.0


class _Seen(msgspec.Struct):
    last: Heartbeat
    received_ns: int
    restarts: int = 0


class HealthMonitorCore:
    """Tracks heartbeats by the monitor's own receive times (host clocks may differ).

    Args:
        settings: Expected services and staleness rule.
    """

    def __init__(self, settings: HealthMonitorSettings) -> None:
        self.settings = settings
        self._seen: dict[str, _Seen] = {}

    def step(self, hb: Heartbeat, received_ns: int) -> None:
        """Record heartbeat ``hb`` received at ``received_ns`` (monitor clock, ns)."""
        prev = self._seen.get(hb.service)
        if prev is None:
            self._seen[hb.service] = _Seen(last=hb, received_ns=received_ns)
            return
        if hb.pid != prev.last.pid:
            prev.restarts += 1
        prev.last = hb
        prev.received_ns = received_ns

    def summary(self, now_ns: int) -> HealthSummary:
        """The health of every expected or seen service at ``now_ns``."""
        names = sorted(set(self.settings.expect) | set(self._seen))
        rows = []
        for name in names:
            seen = self._seen.get(name)
            if seen is None:
                rows.append(
                    ServiceHealth(service=name, healthy=False, status="missing", age_s=-1.0)
                )
                continue
            age_s = (now_ns - seen.received_ns) / 1e9
            status: str = seen.last.status
            if age_s > self.settings.stale_after_periods * seen.last.period_s:
                status = "stale"
            rows.append(
                ServiceHealth(
                    service=name,
                    healthy=status == "ok",
                    status=status,
                    age_s=age_s,
                    restarts=seen.restarts,
                    rejected_total=sum(seen.last.rejected.values()),
                )
            )
        return HealthSummary(
            stamp_ns=now_ns,
            services=tuple(rows),
            all_healthy=bool(rows) and all(r.healthy for r in rows),
        )
