"""A shortened demo (the main job) through the real launcher: every service its own
process, the report's facts checked against its own recording."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from bus import Codec
from bus.mcap_reader import RecordingReader
from bus.messages import ArEvent

from .conftest import REPO_ROOT, SHARED_DATA

DURATION_S = 45


@pytest.mark.timeout(420)
def test_a_short_demo_runs_the_whole_cell_and_reports_from_its_recording(tmp_path: Path) -> None:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"{SHARED_DATA} is absent (the demo's configs point into it)")
    out = tmp_path / "demo"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.cli",
            "demo",
            "--duration",
            str(DURATION_S),
            "--out",
            str(out),
        ],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=400,
    )
    report = json.loads((out / "report.json").read_text())
    assert proc.returncode == 0, (proc.stdout[-2000:], proc.stderr[-2000:], report)
    # Every service of the cell was its own process and healthy at the end.
    services = report["services"]
    expected = {"sim", "skeleton", "arm_tracker", "safety", "robot", "events", "assembly", "ar"}
    assert expected <= set(services), services
    assert all(s["healthy"] for s in services.values()), services
    assert report["safety"]["violations"] == 0
    # The figures come from the recording: count its events again here.
    counts: Counter[str] = Counter()
    placed = 0
    codec = Codec()
    for m in RecordingReader(out / "recording.mcap").messages():
        counts[m.key.split("/", 2)[2]] += 1
        if m.key.endswith("ar/events") and codec.decode(m.data, ArEvent).kind == "placed":
            placed += 1
    assert report["assembly"]["virtual_parts_placed"] == placed
    for stream in (
        "human/skeletons", "tracking/arm", "safety/speed_override", "robot/status",
        "ar/real_parts", "camera/front/overlay_jpeg", "sim/truth/skeletons",
    ):  # fmt: skip
        assert counts[stream] > 0, stream
    # The person came close: the robot slowed or stopped for them; the robot worked.
    assert report["safety"]["slowdowns"] + report["safety"]["stops"] >= 1, report["safety"]
    assert report["tracking"]["skeleton_frames"] > 0 and report["tracking"]["arm_estimates"] > 0
    assert (out / "report.html").read_text().count("data:image/png;base64") == 2  # 2 plots
    assert (out / "demo.png").stat().st_size > 10_000
