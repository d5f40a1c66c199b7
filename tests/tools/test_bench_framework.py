"""The benchmark suite's shape: one table with baseline, ratio, goal and met/MISSED,
the JSON file, the goals summary, ``--profile`` writing a pyinstrument profile, and
usage errors. No timing thresholds: only that the figures exist and hang together."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from tools.bench import PARTS, BenchReport, Goal, Metric

from ..conftest import REPO_ROOT


def _run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", *args],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _report() -> BenchReport:
    r = BenchReport()
    r.add(Metric("a.fast_us", 2.0, "us", goal=Goal(5.0), note="n", baseline=8.0))
    r.add(Metric("a.slow_ms", 30.0, "ms", goal=Goal(15.0), baseline=10.0))
    r.add(Metric("a.speedup", 60.0, "ratio", goal=Goal(50.0, higher_is_better=True)))
    r.add(Metric("a.never_ms", math.inf, "ms", baseline=3.0))
    r.add(Metric("a.plain", 1.0, "flag"))
    return r


def test_the_table_shows_baseline_ratio_goal_and_missed() -> None:
    lines = _report().table().splitlines()
    assert lines[0].split() == [
        "metric", "value", "unit", "baseline", "ratio", "goal", "status", "note"
    ]  # fmt: skip
    rows = {line.split()[0]: line.split() for line in lines[2:]}
    assert rows["a.fast_us"][:7] == ["a.fast_us", "2", "us", "8", "0.25x", "<=", "5"]
    assert rows["a.fast_us"][7] == "met"
    assert rows["a.slow_ms"][3:8] == ["10", "3x", "<=", "15", "MISSED"]
    assert rows["a.speedup"][-1] == "met" and ">=" in rows["a.speedup"]
    assert rows["a.plain"] == ["a.plain", "1", "flag"]


def test_goals_summary_puts_the_missed_first() -> None:
    text = _report().goals().splitlines()
    assert text[0] == "goals: 2 met, 1 MISSED"
    assert text[1].split()[:2] == ["MISSED", "a.slow_ms"]


def test_json_has_baseline_ratio_goal_and_no_infinity(tmp_path: Path) -> None:
    path = tmp_path / "b.json"
    _report().write_json(path)
    doc = json.loads(path.read_text())  # strict: Infinity would not be JSON
    m = doc["metrics"]
    assert m["a.fast_us"] == {
        "value": 2.0,
        "unit": "us",
        "baseline": 8.0,
        "ratio": 0.25,
        "goal": "<= 5",
        "goal_met": True,
    }
    assert m["a.never_ms"]["value"] is None and m["a.never_ms"]["ratio"] is None
    assert "baseline" not in m["a.plain"] and "goal" not in m["a.plain"]
    assert doc["machine"]["cpus"] and "loadavg_5m" in doc["machine"]


def test_every_part_is_registered_and_importable() -> None:
    from tools.bench import load_part

    assert {"bus", "filters", "kinematics", "skeleton", "sim", "safety", "pipeline"} <= set(PARTS)
    assert {"diagnosis", "arm_tracker"} <= set(PARTS)
    for name in PARTS:
        assert callable(load_part(name))


# Thousands of profiled round trips: beside another test they take minutes, alone seconds.
@pytest.mark.alone
def test_profile_writes_a_pyinstrument_page_and_says_where(tmp_path: Path) -> None:
    r = _run("bench", "--profile", "bus", "--quick", "--profile-dir", str(tmp_path))
    assert r.returncode == 0, r.stderr
    page = tmp_path / "profile-bus.html"
    assert f"wrote profile {page}" in r.stdout
    assert "pyinstrument" in page.read_text().lower()
    assert "bus.overhead_ratio" in r.stdout and "goals:" in r.stdout


def test_usage_errors_name_the_problem() -> None:
    r = _run("bench", "nosuchpart")
    assert r.returncode == 2 and "unknown part(s) nosuchpart" in r.stderr
    r = _run("bench", "bus", "--profile", "sim")
    assert r.returncode == 2 and "--profile PART runs PART alone" in r.stderr


def test_metrics_cross_from_a_part_process_whole() -> None:
    from tools.bench.isolated import metrics_from_json, metrics_to_json

    metrics = [
        Metric("a.fast_us", 2.0, "us", Goal(5.0), "a note", 8.0),
        Metric("a.rate", 61.5, "ratio", Goal(50.0, higher_is_better=True)),
        Metric("a.never_ms", float("inf"), "ms", Goal(15.0), baseline=float("nan")),
        Metric("a.plain", -0.25, "m"),
    ]
    back = metrics_from_json(metrics_to_json(metrics))
    assert back[:2] + back[3:] == metrics[:2] + metrics[3:]
    never = back[2]
    assert never.value == float("inf") and never.baseline is not None
    assert never.baseline != never.baseline  # NaN
    assert never.goal == Goal(15.0) and never.status == "MISSED"


def test_a_part_that_fails_in_its_process_is_reported_and_the_rest_still_run(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import argparse

    from tools.bench import command
    from tools.bench.isolated import BenchPartError, run_isolated

    # The real child, asked for a part it does not know, exits with argparse's 2.
    with pytest.raises(BenchPartError, match=r"bench part nosuch failed \(exit code 2\)") as e:
        run_isolated("nosuch", BenchReport(), command.BenchOptions(quick=True))
    assert e.value.part == "nosuch" and e.value.returncode == 2

    ran: list[str] = []

    def fake(part: str, report: BenchReport, opts: object) -> None:
        ran.append(part)
        if part == "sim":
            raise BenchPartError(part, 1, "Traceback ... boom")
        report.add(Metric(f"{part}.x", 1.0, "ms", Goal(2.0)))

    monkeypatch.setattr(command, "run_isolated", fake)
    args = argparse.Namespace(
        parts=["bus", "sim", "kinematics"],
        quick=True,
        long=False,
        json=None,
        profile=None,
        profile_dir=None,
    )
    assert command.run(args) == 1
    out = capsys.readouterr()
    assert ran == ["bus", "sim", "kinematics"]
    assert "bench part sim failed (exit code 1): Traceback ... boom" in out.err
    assert "part(s) failed: sim" in out.err
    assert "goals: 2 met, 0 MISSED" in out.out
