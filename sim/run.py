"""Running a simulation for a stretch of cell time, as fast as it goes or paced to the
wall clock (tests, evaluations, benchmarks; the real-time node paces itself)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

from sim.engine import CellSim
from sim.outputs import SimOutput

__all__ = ["run"]


def run(
    sim: CellSim,
    duration_s: float,
    sink: Callable[[SimOutput], None] | None = None,
    realtime: bool = False,
    step_s: float = 0.01,
) -> Iterator[SimOutput] | None:
    """Run ``sim`` for ``duration_s`` of cell time.

    Args:
        sim: The simulator.
        duration_s: Cell time to simulate.
        sink: Called with every output; if None, the outputs are yielded instead.
        realtime: Pace the run to the wall clock (else as fast as possible).
        step_s: Granularity of :meth:`CellSim.advance` calls.
    """

    def gen() -> Iterator[SimOutput]:
        t0_wall = time.monotonic()
        end = sim.start_ns + int(duration_s * 1e9)
        t = sim.start_ns
        while t < end:
            t = min(end, t + int(step_s * 1e9))
            if realtime:
                lag = (t - sim.start_ns) / 1e9 - (time.monotonic() - t0_wall)
                if lag > 0:
                    time.sleep(lag)
            yield from sim.advance(t)

    if sink is None:
        return gen()
    for out in gen():
        sink(out)
    return None
