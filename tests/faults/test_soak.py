"""The soak (``make soak``; issue 12): the demo cell, split in two hosts with their own
routers, for ``--soak-minutes`` (30) with a random fault every 15-40 s, then a table
of what happened: faults injected, stops within the 100 ms goal after each input's
deadline, the longest, overrides lost from the recording, and the services' memory at
the start and the end.

Faults: SIGKILL of the skeleton tracker, the supervisor, the simulator (cameras and
controller) or the arm tracker, and partitions of 1-25 s of the link between the
hosts (closed connections, or a silent link that zenoh's 10 s lease may give up on):
see tests/faults/demo_faults.py for the split. The partition soak of
tests/faults/test_partition.py measures the robot host's own stop and recovery
more finely, on a smaller cell.
"""

from __future__ import annotations

import random
import time
from pathlib import Path

import pytest

from .demo_faults import OTHER_VICTIMS, SAFETY_VICTIMS, demo_cell, judge_faults, verdict_lines

GOAL_S = 0.1
#: Each fault drawn from: the safety inputs' victims twice as often as the others.
FAULTS = (*SAFETY_VICTIMS, *SAFETY_VICTIMS, *OTHER_VICTIMS, "partition", "partition")


@pytest.mark.soak
@pytest.mark.timeout(0)
def test_soak_demo_with_random_kills_and_partitions(
    tmp_path: Path, port: int, request: pytest.FixtureRequest
) -> None:
    minutes = float(request.config.getoption("--soak-minutes"))
    rng = random.Random(12)
    with demo_cell(tmp_path, port, split=True) as cell:
        time.sleep(5.0)
        rss_start = cell.rss_mb()
        end = time.monotonic() + 60.0 * minutes
        while time.monotonic() < end:
            time.sleep(rng.uniform(15.0, 40.0))
            what = rng.choice(FAULTS)
            if what == "partition":
                cell.partition(rng.uniform(1.0, 25.0), silent=rng.random() < 0.5)
            else:
                cell.kill(what)
        rss_end = cell.rss_mb()
    verdicts, missing, recorded = judge_faults(tmp_path / "demo" / "recording.mcap", cell.faults)
    print("\n" + "\n".join(verdict_lines(verdicts)))
    safety = [v for v in verdicts if v.fault.victim in (*SAFETY_VICTIMS, "partition")]
    lat = [
        v.commanded_s
        if v.fault.victim == "safety"
        else v.stopped_s
        if v.fault.victim == "robot"
        else v.decided_s
        for v in safety
    ]
    within = sum(1 for x in lat if x is not None and x <= GOAL_S)
    worst = max((x for x in lat if x is not None), default=float("nan"))
    cuts = sum(1 for f in cell.faults if f.victim == "partition")
    both = sorted(set(rss_start) & set(rss_end))
    mem0 = sum(rss_start[n] for n in both)
    mem1 = sum(rss_end[n] for n in both)
    rows = [
        ("minutes", f"{minutes:.1f}"),
        (
            "faults injected",
            f"{len(cell.faults)}: {len(cell.faults) - cuts} kills, {cuts} partitions"
            f" ({len(safety)} took a safety input away)",
        ),
        ("stops within 100 ms of the deadline", f"{within} / {len(safety)}"),
        ("max stop latency", f"{worst * 1000:.1f} ms" + ("" if worst <= GOAL_S else " MISSED")),
        ("overrides above 0 after a deadline", f"{sum(v.faster_after_deadline for v in safety)}"),
        ("overrides lost from the recording", f"{missing} of {recorded}"),
        ("memory at start / end (services)", f"{mem0:.0f} MB / {mem1:.0f} MB"),
    ]
    # Per service: a restarted one starts afresh, so its end is its last life's.
    rows += [(f"  {n}", f"{rss_start[n]:.0f} MB / {rss_end[n]:.0f} MB") for n in both]
    width = max(len(a) for a, _ in rows)
    print("\n".join(f"{a:<{width}}  {b}" for a, b in rows))
    assert all(x is not None for x in lat), verdicts
    assert all(v.faster_after_deadline == 0 for v in safety), verdicts
    assert missing <= 0.01 * recorded
    assert mem1 < 1.5 * mem0 + 200.0, (rss_start, rss_end)
