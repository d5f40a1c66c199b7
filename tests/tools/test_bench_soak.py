"""``make soak`` only: the pipeline benchmark's 10-minute run (2 cameras, 2 people at
30 fps through the real services) and its memory-flatness check. The check is on
memory (MiB per minute of the services' resident sets), not on timing."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from ..conftest import REPO_ROOT


@pytest.mark.soak
@pytest.mark.timeout(1800)
def test_the_services_memory_stays_flat_over_ten_minutes(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    r = subprocess.run(
        [
            sys.executable, "-m", "tools.cli", "bench", "pipeline", "--quick", "--long",
            "--json", str(out),
        ],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=1700,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    m = json.loads(out.read_text())["metrics"]
    slope = m["pipeline.long_rss_slope_mb_per_min"]
    print(next(line for line in r.stdout.splitlines() if "long_rss_slope" in line))
    assert slope["goal_met"], f"resident set grows {slope['value']:.2f} MiB/min ({slope})"
    assert m["pipeline.long_frames_dropped"]["value"] is not None
