"""The shape every benchmark shares: named metrics with units, a table, a JSON file.

``hricell bench PART [--quick] [--json FILE]`` prints a table and writes
``{"metrics": {"<part>.<name>": {"value": number, "unit": "..."}}, "machine": {...}}``.
Each part measures its figure next to a baseline in the same run; ratios are
the result on noisy machines, absolute times are context.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["BenchReport", "Goal", "Metric", "machine_info", "percentile"]


@dataclass(frozen=True)
class Goal:
    """A target for a metric: ``value <= limit`` (or ``>=`` when ``higher_is_better``)."""

    limit: float
    higher_is_better: bool = False

    def met(self, value: float) -> bool:
        """Whether ``value`` meets the goal."""
        return value >= self.limit if self.higher_is_better else value <= self.limit

    def describe(self) -> str:
        """``<= 1.3`` or ``>= 50``."""
        return f"{'>=' if self.higher_is_better else '<='} {self.limit:g}"


@dataclass(frozen=True)
class Metric:
    """One measured figure.

    Attributes:
        name: ``<part>.<name>``.
        value: The number.
        unit: Its unit (``us``, ``ms``, ``ratio``, ``fraction``, ...).
        goal: The target, if the issue names one.
        note: Context shown in the table (e.g. the baseline it is compared with).
    """

    name: str
    value: float
    unit: str
    goal: Goal | None = None
    note: str = ""


@dataclass
class BenchReport:
    """Metrics gathered over one ``hricell bench`` run."""

    metrics: list[Metric] = field(default_factory=list)
    started: float = field(default_factory=time.time)

    def add(self, metric: Metric) -> None:
        """Record ``metric``."""
        self.metrics.append(metric)

    def table(self) -> str:
        """A plain-text table: name, value, unit, goal and whether it was met."""
        rows = [("metric", "value", "unit", "goal", "status", "note")]
        for m in self.metrics:
            status = "" if m.goal is None else ("met" if m.goal.met(m.value) else "MISSED")
            goal = "" if m.goal is None else m.goal.describe()
            rows.append((m.name, f"{m.value:.4g}", m.unit, goal, status, m.note))
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        lines = [
            "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows
        ]
        lines.insert(1, "  ".join("-" * w for w in widths))
        return "\n".join(lines)

    def to_json(self) -> dict[str, object]:
        """The documented JSON shape."""
        return {
            "metrics": {
                m.name: {
                    "value": m.value,
                    "unit": m.unit,
                    **(
                        {"goal": m.goal.describe(), "goal_met": m.goal.met(m.value)}
                        if m.goal
                        else {}
                    ),
                }
                for m in self.metrics
            },
            "machine": machine_info(),
            "started_unix_s": self.started,
        }

    def write_json(self, path: Path) -> None:
        """Write :meth:`to_json` to ``path``."""
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_json(), indent=2) + "\n")


def machine_info() -> dict[str, object]:
    """What the figures were measured on."""
    load = os.getloadavg() if hasattr(os, "getloadavg") else (0.0, 0.0, 0.0)
    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "loadavg_1m": load[0],
    }


def percentile(sorted_values: list[float], q: float) -> float:
    """The ``q``-quantile (0..1) of already sorted values, nearest-rank."""
    if not sorted_values:
        raise ValueError("percentile of no values")
    i = min(len(sorted_values) - 1, max(0, round(q * (len(sorted_values) - 1))))
    return sorted_values[i]


#: A benchmark part: fills the report; ``quick`` shortens it for smoke runs.
PartFn = Callable[[BenchReport, bool], None]
