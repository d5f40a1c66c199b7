"""``hricell bench pipeline --quick`` through real processes: a router, two skeleton
trackers and the safety supervisor launched by ``hricell launch``, frames played over
zenoh. Checks that every documented metric is there and that the figures hang
together (orders, counts, baselines), never how fast anything is. Run with
``--profile pipeline`` so the same run also checks the profiles."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from ..conftest import REPO_ROOT


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, str, str, Path]:
    tmp = tmp_path_factory.mktemp("bench")
    out = tmp / "bench.json"
    r = subprocess.run(
        [
            sys.executable, "-m", "tools.cli", "bench", "--profile", "pipeline", "--quick",
            "--json", str(out), "--profile-dir", str(tmp),
        ],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=280,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(out.read_text()), r.stdout, r.stderr, tmp


def _value(doc: dict, name: str) -> float:
    v = doc["metrics"][name]["value"]
    return math.inf if v is None else float(v)  # null: no override ever answered


def test_the_documented_metrics_exist_with_units_goals_and_baselines(quick_run) -> None:
    doc, stdout, _, _ = quick_run
    m = doc["metrics"]
    for name in (
        "pipeline.latency_p50_ms",
        "pipeline.latency_p99_ms",
        "pipeline.latency_max_ms",
        "pipeline.frames_dropped",
        "pipeline.latency_p99_ms_2p_2c",
        "pipeline.frames_dropped_2p_2c",
        "pipeline.skeleton_latency_p50_ms",
        "pipeline.supervisor_latency_p50_ms",
        "pipeline.frame_transit_p50_ms",
        "pipeline.tracker_ms_2p",
        "pipeline.tracker_ms_2p_paced",
        "pipeline.rss_growth_mb",
    ):
        assert name in m and m[name]["unit"], name
    assert m["pipeline.latency_p99_ms"]["goal"] == "<= 15"
    assert m["pipeline.frames_dropped"]["goal"] == "<= 0"
    for name in ("pipeline.latency_p50_ms", "pipeline.latency_p99_ms"):
        assert m[name]["baseline"] > 0  # the same frames in one process
    # The table prints the goal rows with met or MISSED.
    row = next(line for line in stdout.splitlines() if line.startswith("pipeline.latency_p99_ms "))
    assert "<= 15" in row and ("met" in row.split() or "MISSED" in row.split())


def test_the_figures_hang_together(quick_run) -> None:
    doc, _, _, _ = quick_run
    p50, p99, top = (_value(doc, f"pipeline.latency_{q}_ms") for q in ("p50", "p99", "max"))
    assert 0 < p50 <= p99 <= top
    assert _value(doc, "pipeline.latency_p99_ms_2p_2c") == p99  # the same point
    dropped = _value(doc, "pipeline.frames_dropped")
    # 2 s at 30 fps, 2 cameras: some frames were tracked, none counted twice.
    assert 0 <= dropped < 2 * 60 and dropped == int(dropped)
    assert _value(doc, "pipeline.skeleton_latency_p50_ms") > 0
    assert _value(doc, "pipeline.frame_transit_p50_ms") > 0
    assert _value(doc, "pipeline.tracker_ms_2p") > 0
    # The paced run's baseline is the back-to-back run's median.
    paced = doc["metrics"]["pipeline.tracker_ms_2p_paced"]
    assert paced["value"] > 0 and paced["baseline"] == _value(doc, "pipeline.tracker_ms_2p")
    assert math.isfinite(_value(doc, "pipeline.rss_growth_mb"))


def test_profile_pipeline_writes_the_bench_profile_and_one_per_service(quick_run) -> None:
    _, stdout, stderr, tmp = quick_run
    page = tmp / "profile-pipeline.html"
    assert f"wrote profile {page}" in stdout and page.stat().st_size > 0
    assert "py-spy failed" not in stderr and "py-spy is not installed" not in stderr, stderr
    for service in ("skeleton_cam0", "skeleton_cam1", "safety"):
        svg = tmp / f"profile-pipeline-{service}.svg"
        assert f"wrote profile {svg}" in stdout
        assert "<svg" in svg.read_text()[:2000]
