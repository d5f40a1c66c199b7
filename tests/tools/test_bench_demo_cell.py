"""The pipeline benchmark's account of how its cell differs from the demo's, read from
both configs (the demo cell's own rows run in ``make bench``, not here: the cell takes
minutes to come up)."""

from __future__ import annotations

from tools.bench.framework import BenchReport
from tools.bench.pipeline_demo import DemoCellResult, cell_differences, report_demo_cell


def test_the_bench_says_how_its_cell_differs_from_the_demos() -> None:
    lines = cell_differences()
    text = "\n".join(lines)
    # From configs/demo.toml: the cameras' rates, its one tracker, its safety config.
    assert "front 15 fps" in text and "table 5 fps" in text
    assert "skeleton on front" in text and "demo_safety.toml" in text
    # From the bench's own cell.
    assert "cam0 30 fps" in text and "skeleton_cam1" in text
    assert any(line.startswith("timed:") for line in lines)


def test_the_demo_cell_rows_per_camera_with_their_baselines() -> None:
    result = DemoCellResult(
        published_ms={"front": [10.0, 12.0, 30.0]},
        sensor_ms={"front": [31.0, 33.0, 51.0]},
        frames={"front": 5},
        tracked={"front": 3},
        unanswered={"front": 0},
        cost={"skeleton": {"cpu_s_per_s": 0.4}, "router_cellpc": {"cpu_s_per_s": None}},
        window_s=40.0,
    )
    report = BenchReport()
    report_demo_cell(report, result, {"front": [4.0, 5.0, 6.0]})
    rows = {m.name: m for m in report.metrics}
    p50 = rows["pipeline.demo_cell_latency_p50_ms_front"]
    p99 = rows["pipeline.demo_cell_latency_p99_ms_front"]
    assert (p50.value, p50.baseline) == (12.0, 5.0) and p50.ratio == 2.4
    assert (p99.value, p99.baseline) == (30.0, 6.0)
    assert "sensor stamp p50 33.0" in p50.note and "skeleton 0.40" in p50.note
    assert rows["pipeline.demo_cell_frames_dropped_front"].value == 2.0
