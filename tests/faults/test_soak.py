"""The soak (``make soak``; issue 12): the demo cell for ``--soak-minutes`` (30) with a
random fault every 15-40 s, then a table of what happened: faults injected, stops
within the 100 ms goal after each input's deadline, the longest, overrides lost from
the recording, and the services' memory at the start and the end.

Faults: SIGKILL of the skeleton tracker, the supervisor, the simulator (cameras and
controller) or the arm tracker. Network partitions need two hosts and are soaked in
tests/faults/test_partition.py's own soak variant.
"""

from __future__ import annotations

import random
import time
from pathlib import Path

import pytest

from .demo_faults import OTHER_VICTIMS, SAFETY_VICTIMS, demo_cell, judge_kills, verdict_lines

GOAL_S = 0.1


@pytest.mark.soak
@pytest.mark.timeout(0)
def test_soak_demo_with_random_kills(
    tmp_path: Path, port: int, request: pytest.FixtureRequest
) -> None:
    minutes = float(request.config.getoption("--soak-minutes"))
    rng = random.Random(12)
    with demo_cell(tmp_path, port) as cell:
        time.sleep(5.0)
        rss_start = cell.rss_mb()
        end = time.monotonic() + 60.0 * minutes
        while time.monotonic() < end:
            time.sleep(rng.uniform(15.0, 40.0))
            cell.kill(rng.choice(SAFETY_VICTIMS + SAFETY_VICTIMS + OTHER_VICTIMS))
        rss_end = cell.rss_mb()
    verdicts, missing, recorded = judge_kills(tmp_path / "demo" / "recording.mcap", cell.kills)
    print("\n".join(verdict_lines(verdicts)))
    safety = [v for v in verdicts if v.kill.victim in SAFETY_VICTIMS]
    lat = [v.commanded_s if v.kill.victim == "safety" else v.decided_s for v in safety]
    within = sum(1 for x in lat if x is not None and x <= GOAL_S)
    worst = max((x for x in lat if x is not None), default=float("nan"))
    both = sorted(set(rss_start) & set(rss_end))
    mem0 = sum(rss_start[n] for n in both)
    mem1 = sum(rss_end[n] for n in both)
    rows = [
        ("minutes", f"{minutes:.1f}"),
        ("faults injected", f"{len(cell.kills)} ({len(safety)} of safety inputs)"),
        ("stops within 100 ms of the deadline", f"{within} / {len(safety)}"),
        ("max stop latency", f"{worst * 1000:.1f} ms" + ("" if worst <= GOAL_S else " MISSED")),
        ("overrides lost from the recording", f"{missing} of {recorded}"),
        ("memory at start / end (services)", f"{mem0:.0f} MB / {mem1:.0f} MB"),
    ]
    width = max(len(a) for a, _ in rows)
    print("\n".join(f"{a:<{width}}  {b}" for a, b in rows))
    assert all(x is not None for x in lat), verdicts
    assert all(v.faster_after_deadline == 0 for v in safety), verdicts
    assert missing <= 0.01 * recorded
    assert mem1 < 1.5 * mem0 + 200.0, (rss_start, rss_end)
