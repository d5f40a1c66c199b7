"""The resident memory of the cell's service processes over a benchmark run.

Memory that grows with run length (a per-frame allocation kept somewhere) shows
as a slope of the resident set over a long run; a short run shows only the
first-use growth (caches, buffers), which is why the flatness check is the
10-minute ``--long`` run.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np

__all__ = ["MemoryWatch", "cpu_s", "rss_mb"]


def rss_mb(pid: int) -> float | None:
    """Resident memory of process ``pid`` in MiB (None if it is gone or not Linux)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        return None
    return None


def cpu_s(pid: int) -> float | None:
    """CPU time (user + system) process ``pid`` has used, seconds (None if it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        # Fields 14 and 15 of proc(5), counted after the command name's closing parenthesis.
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


class MemoryWatch:
    """Samples the resident set of ``pids`` every ``period_s`` while in a ``with`` block.

    Args:
        pids: Service name -> process id.
        period_s: Sampling period.
    """

    def __init__(self, pids: dict[str, int], period_s: float) -> None:
        self.pids = pids
        self.samples: list[tuple[float, dict[str, float]]] = []
        self._stop = threading.Event()
        self._period_s = period_s
        self._thread = threading.Thread(target=self._loop, name="bench-rss", daemon=True)

    def sample(self) -> dict[str, float]:
        """Take one sample now (a process that is gone is left out)."""
        got = {s: rss_mb(p) for s, p in self.pids.items()}
        now = {s: v for s, v in got.items() if v is not None}
        self.samples.append((time.monotonic(), now))
        return now

    def _loop(self) -> None:
        while not self._stop.wait(self._period_s):
            self.sample()

    def __enter__(self) -> MemoryWatch:
        self.sample()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.sample()

    @property
    def span_s(self) -> float:
        """Time from the first sample to the last."""
        return self.samples[-1][0] - self.samples[0][0] if self.samples else 0.0

    def first_last_mb(self) -> dict[str, tuple[float, float]]:
        """Per service: (first, last) resident MiB."""
        first, last = self.samples[0][1], self.samples[-1][1]
        return {s: (first[s], last[s]) for s in first if s in last}

    def slope_mb_per_min(self, skip_s: float) -> dict[str, float]:
        """Per service: least-squares slope of its resident set after the first ``skip_s``."""
        t0 = self.samples[0][0]
        out = {}
        for s in self.pids:
            pts = [(t - t0, v[s]) for t, v in self.samples if t - t0 >= skip_s and s in v]
            if len(pts) >= 3:
                t, v = np.array(pts).T
                out[s] = float(np.polyfit(t / 60.0, v, 1)[0])
        return out
