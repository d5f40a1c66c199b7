"""How fast the machine ran while each bench part ran.

A shared host's speed is not constant: on the 2-core machine these benchmarks were
written on, one fixed piece of pure-Python work took 0.48-0.97 s from one run to the
next, seconds apart, with the machine otherwise idle and no steal time reported. An
absolute figure (the pipeline's p99 latency) moves with it. So the bench command
times a fixed piece of work (:func:`gauge_work`, about 1.5 ms of one core) once a second
on a thread of its own while the parts run, in thread CPU time: the cost of the same
work over the fastest sample of the whole run is the machine's *slowdown* at that
moment (1.0: as fast as it got). Each part's median and worst slowdown go in the
report beside its figures, as context. It costs about 0.15 % of one core.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from types import TracebackType

import numpy as np

__all__ = ["GaugeSample", "MachineGauge", "Slowdown", "gauge_work", "slowdown_over"]

#: Loop turns of :func:`gauge_work`: about 1.5 ms on this machine at its fastest.
WORK_TURNS = 20_000


def gauge_work(turns: int = WORK_TURNS) -> int:
    """The fixed work: ``turns`` turns of a small integer loop (the interpreter's own
    speed, as the services' Python code sees it). Returns a checksum so it is not
    optimised away."""
    acc = 0
    for i in range(turns):
        acc = (acc + i * i) % 1_000_003
    return acc


@dataclass(frozen=True)
class GaugeSample:
    """One timing of the work: when (``time.monotonic()``, s) and its CPU cost, s."""

    at_s: float
    cost_s: float


@dataclass(frozen=True)
class Slowdown:
    """The machine over one window: the median and worst cost of the work over the
    fastest sample of the run, and how many samples fell in the window."""

    p50: float
    worst: float
    samples: int


def slowdown_over(samples: list[GaugeSample], start_s: float, end_s: float) -> Slowdown | None:
    """The slowdown over ``[start_s, end_s]`` (``time.monotonic()`` seconds), relative to
    the fastest of all ``samples``; None if no sample fell in the window."""
    inside = [s.cost_s for s in samples if start_s <= s.at_s <= end_s]
    if not inside:
        return None
    fastest = min(s.cost_s for s in samples)
    ratios = np.asarray(inside) / fastest
    return Slowdown(float(np.median(ratios)), float(ratios.max()), len(inside))


class MachineGauge:
    """Times :func:`gauge_work` every ``period_s`` on a daemon thread while open.

    Args:
        period_s: Seconds between samples.
        turns: The work's size (see :func:`gauge_work`).
    """

    def __init__(self, period_s: float = 1.0, turns: int = WORK_TURNS) -> None:
        if not period_s > 0:
            raise ValueError(f"machine gauge period_s = {period_s}, must be > 0")
        self.period_s = period_s
        self.turns = turns
        self._samples: list[GaugeSample] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="bench-machine-gauge", daemon=True)

    def __enter__(self) -> MachineGauge:
        self._thread.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    @property
    def samples(self) -> list[GaugeSample]:
        """The samples so far."""
        with self._lock:
            return list(self._samples)

    def _loop(self) -> None:
        while True:
            c0 = time.thread_time()
            gauge_work(self.turns)
            sample = GaugeSample(time.monotonic(), time.thread_time() - c0)
            with self._lock:
                self._samples.append(sample)
            if self._stop.wait(self.period_s):
                return
