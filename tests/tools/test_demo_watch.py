"""The demo's health verdict (issue 25): taken over the run, not over its shutdown."""

from __future__ import annotations

from bus.messages import HealthSummary, ServiceHealth
from tools.demo.command import _Watch


def _summary(healthy: bool) -> HealthSummary:
    row = ServiceHealth(
        service="safety", healthy=healthy, status="ok" if healthy else "degraded", age_s=0.1
    )
    return HealthSummary(stamp_ns=1, services=(row,), all_healthy=healthy)


def test_summaries_after_the_run_ended_do_not_count() -> None:
    watch = _Watch()
    for _ in range(10):
        watch.on_health(_summary(True))
    watch.end()
    # Stopping services: the supervisor's inputs go stale and it says so.
    for _ in range(10):
        watch.on_health(_summary(False))
    rows = watch.health_rows()
    assert rows["safety"]["healthy"] and rows["safety"]["healthy_share"] == 1.0


def test_a_service_unhealthy_at_the_end_of_the_run_is_so_reported() -> None:
    watch = _Watch()
    for healthy in [True] * 10 + [False] * 4:
        watch.on_health(_summary(healthy))
    watch.end()
    rows = watch.health_rows()
    assert not rows["safety"]["healthy"] and rows["safety"]["status"] == "degraded"
