"""Each service's cost from its recorded heartbeats (``health/<instance>``).

A heartbeat carries the process's CPU seconds since it started (``cpu_s``, every
thread, user + system), its resident set now (``rss_bytes``) and its proportional
set (``pss_bytes``, read every 10 s), beside its own ``uptime_s``. The resident sets
count a shared library's pages once in every process that maps it (numba's LLVM
library is most of a compiling process's), so they over-count a cell's memory; the
proportional sets divide each shared page among its processes and sum to the memory
the cell takes. A service's CPU share over a span is the difference of ``cpu_s`` over
the difference of ``uptime_s`` between two of its heartbeats: both from the process's
own clocks, so the bus's delays do not enter. Only the beats of a running process
count (not its ``stopping`` one: shutting down is not the cell's work), from its first
heartbeat on (importing and loading before it are start-up); a service restarted
during the run (a new ``pid``) is summed over its processes.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from bus.messages import Heartbeat

__all__ = ["COST_COLUMNS", "LAST_S", "ServiceCost", "cost_rows", "cost_total_row"]

#: The span of the recent CPU share, seconds.
LAST_S = 30.0
#: The header of :func:`cost_rows`.
COST_COLUMNS = (
    "service",
    "CPU s/s (run)",
    f"CPU s/s (last {LAST_S:.0f} s)",
    "RSS peak MB",
    "RSS last MB",
    "PSS last MB",
)


def _share(beats: list[Heartbeat]) -> tuple[float, float]:
    """(CPU seconds, uptime seconds) between consecutive beats of the same process."""
    cpu = up = 0.0
    for a, b in itertools.pairwise(beats):
        if a.pid == b.pid and b.uptime_s > a.uptime_s:
            cpu += b.cpu_s - a.cpu_s
            up += b.uptime_s - a.uptime_s
    return cpu, up


@dataclass
class ServiceCost:
    """Collects heartbeats, in recording order, into ``services_cost``."""

    beats: dict[str, list[Heartbeat]] = field(default_factory=dict)

    def on_heartbeat(self, hb: Heartbeat) -> None:
        """One recorded heartbeat."""
        if hb.status != "stopping":
            self.beats.setdefault(hb.service, []).append(hb)

    def report(self, last_s: float = LAST_S) -> dict[str, dict[str, Any]]:
        """Per instance: ``cpu_s_per_s`` (mean over the run after its first heartbeat),
        ``cpu_s_per_s_last`` (over its last ``last_s`` seconds of uptime),
        ``rss_peak_mb``, ``rss_last_mb``, ``pss_last_mb`` (10^6 bytes; the last
        reading of the last process), ``heartbeats``, ``span_s`` (the
        uptime the mean covers) and ``processes`` (distinct pids). A figure its
        heartbeats cannot give (one beat; no ``rss_bytes``) is None."""
        out = {}
        for name, beats in sorted(self.beats.items()):
            cpu, up = _share(beats)
            last = beats[-1]
            recent = [
                b for b in beats if b.pid == last.pid and b.uptime_s >= last.uptime_s - last_s
            ]
            cpu_r, up_r = _share(recent)
            rss = [b.rss_bytes for b in beats if b.rss_bytes > 0]
            pss = [b.pss_bytes for b in beats if b.pss_bytes > 0 and b.pid == last.pid]
            out[name] = {
                "cpu_s_per_s": round(cpu / up, 3) if up > 0 else None,
                "cpu_s_per_s_last": round(cpu_r / up_r, 3) if up_r > 0 else None,
                "rss_peak_mb": round(max(rss) / 1e6, 1) if rss else None,
                "rss_last_mb": round(last.rss_bytes / 1e6, 1) if last.rss_bytes else None,
                "pss_last_mb": round(pss[-1] / 1e6, 1) if pss else None,
                "heartbeats": len(beats),
                "span_s": round(up, 1),
                "processes": len({b.pid for b in beats}),
            }
        return out


def _fmt(v: object, digits: int) -> str:
    return "-" if not isinstance(v, int | float) else f"{v:.{digits}f}"


def cost_rows(services_cost: Mapping[str, Mapping[str, Any]]) -> list[tuple[str, ...]]:
    """The report's ``services_cost`` as table rows under :data:`COST_COLUMNS`, the
    costliest CPU first (strings; ``-`` where a figure is unknown)."""
    order = sorted(services_cost.items(), key=lambda kv: -(kv[1].get("cpu_s_per_s") or 0.0))
    return [
        (
            name,
            _fmt(c.get("cpu_s_per_s"), 3),
            _fmt(c.get("cpu_s_per_s_last"), 3),
            _fmt(c.get("rss_peak_mb"), 1),
            _fmt(c.get("rss_last_mb"), 1),
            _fmt(c.get("pss_last_mb"), 1),
        )
        for name, c in order
    ]


def cost_total_row(services_cost: Mapping[str, Mapping[str, Any]]) -> tuple[str, ...]:
    """The sum over every service under :data:`COST_COLUMNS` (``-`` where a service's
    figure is unknown): the cell's CPU share and memory."""

    def total(key: str, digits: int) -> str:
        values = [c.get(key) for c in services_cost.values()]
        known = [v for v in values if isinstance(v, int | float)]
        return _fmt(sum(known), digits) if known and len(known) == len(values) else "-"

    return (
        "all",
        total("cpu_s_per_s", 3),
        total("cpu_s_per_s_last", 3),
        total("rss_peak_mb", 1),
        total("rss_last_mb", 1),
        total("pss_last_mb", 1),
    )
