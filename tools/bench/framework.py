"""The shape every benchmark shares: named metrics with units, a table, a JSON file.

``hricell bench PART [--quick] [--json FILE]`` prints a table and writes
``{"metrics": {"<part>.<name>": {"value": number, "unit": "...", "baseline": number,
"ratio": number, "goal": "<= 15", "goal_met": bool}}, "machine": {...}}`` (baseline,
ratio and goal only where a metric has them). Each part measures its figure next to
a baseline in the same run; ratios are the result on noisy machines, absolute times
are context.
"""

from __future__ import annotations

import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["BenchOptions", "BenchReport", "Goal", "Metric", "machine_info", "percentile"]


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
        baseline: The same quantity measured the naive or reference way in the same
            run (same unit); the table shows it and ``value / baseline``.
    """

    name: str
    value: float
    unit: str
    goal: Goal | None = None
    note: str = ""
    baseline: float | None = None

    @property
    def ratio(self) -> float | None:
        """``value / baseline`` (None without a usable baseline)."""
        if self.baseline is None or not self.baseline:
            return None
        return self.value / self.baseline

    @property
    def status(self) -> str:
        """``met``, ``MISSED`` or "" (no goal)."""
        if self.goal is None:
            return ""
        return "met" if self.goal.met(self.value) else "MISSED"


@dataclass
class BenchReport:
    """Metrics gathered over one ``hricell bench`` run."""

    metrics: list[Metric] = field(default_factory=list)
    started: float = field(default_factory=time.time)

    def add(self, metric: Metric) -> None:
        """Record ``metric``."""
        self.metrics.append(metric)

    def table(self) -> str:
        """A plain-text table: name, value, unit, baseline, ratio, goal, met/MISSED, note."""
        rows = [("metric", "value", "unit", "baseline", "ratio", "goal", "status", "note")]
        for m in self.metrics:
            goal = "" if m.goal is None else m.goal.describe()
            base = "" if m.baseline is None else f"{m.baseline:.4g}"
            ratio = "" if m.ratio is None else f"{m.ratio:.3g}x"
            rows.append((m.name, f"{m.value:.4g}", m.unit, base, ratio, goal, m.status, m.note))
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        lines = [
            "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows
        ]
        lines.insert(1, "  ".join("-" * w for w in widths))
        return "\n".join(lines)

    def goals(self) -> str:
        """The goals alone: one line per metric that has one, the MISSED ones first."""
        with_goal = sorted((m for m in self.metrics if m.goal), key=lambda m: m.status != "MISSED")
        if not with_goal:
            return "no goals in these parts"
        missed = sum(m.status == "MISSED" for m in with_goal)
        lines = [f"goals: {len(with_goal) - missed} met, {missed} MISSED"]
        for m in with_goal:
            assert m.goal is not None
            lines.append(
                f"  {m.status:6}  {m.name} = {m.value:.4g} {m.unit} (goal {m.goal.describe()})"
            )
        return "\n".join(lines)

    def to_json(self) -> dict[str, object]:
        """The documented JSON shape (a value that is not finite, such as the latency of
        a frame no override ever answered, is ``null``: JSON has no infinity)."""
        return {
            "metrics": {
                m.name: {
                    "value": _finite(m.value),
                    "unit": m.unit,
                    **({} if m.baseline is None else {"baseline": _finite(m.baseline)}),
                    **({} if m.ratio is None else {"ratio": _finite(m.ratio)}),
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
        path.write_text(json.dumps(self.to_json(), indent=2, allow_nan=False) + "\n")


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def machine_info() -> dict[str, object]:
    """What the figures were measured on."""
    load = os.getloadavg() if hasattr(os, "getloadavg") else (0.0, 0.0, 0.0)
    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "loadavg_1m": load[0],
        "loadavg_5m": load[1],
        "loadavg_15m": load[2],
    }


def percentile(sorted_values: list[float], q: float) -> float:
    """The ``q``-quantile (0..1) of already sorted values, nearest-rank."""
    if not sorted_values:
        raise ValueError("percentile of no values")
    i = min(len(sorted_values) - 1, max(0, round(q * (len(sorted_values) - 1))))
    return sorted_values[i]


@dataclass(frozen=True)
class BenchOptions:
    """How a part runs.

    Attributes:
        quick: Short runs for smoke tests (fewer points, fewer samples).
        long: The run-length variants too (the pipeline's 10-minute memory check).
        profile_dir: Where a part may write profiles of its own processes (the
            pipeline profiles its services with py-spy); None for no profiling.
    """

    quick: bool = False
    long: bool = False
    profile_dir: Path | None = None


#: A benchmark part: fills the report as its options say.
PartFn = Callable[[BenchReport, BenchOptions], None]
