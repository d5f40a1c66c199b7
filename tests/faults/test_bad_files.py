"""Broken config, robot, safety and calibration files: one clear ``file:field: problem``
line, exit code 2, and nothing started (no child process left behind).

Extends tests/services/test_cellconfig.py (which checks the cell config's errors in-process)
to the commands a person runs and to the files a cell config refers to.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from bus import CalibrationError
from bus.calibration_file import SCHEMA, read_calibration
from configs import CONFIGS_DIR

from ..conftest import REPO_ROOT, free_port


def _cell(port: int) -> str:
    return f"""\
[cell]
id = "bf"

[launcher]
heartbeat_period_s = 0.2

[[hosts]]
name = "a"
services = ["mon", "safety"]
[hosts.router]
listen = ["tcp/127.0.0.1:{port}"]

[services.mon]
kind = "health_monitor"

[services.safety]
kind = "safety_supervisor"
config = "safety.toml"
robot = "robots/arm.toml"
"""


def _sub(old: str, new: str) -> Callable[[str], str]:
    def edit(text: str) -> str:
        assert re.search(old, text, flags=re.M), old
        return re.sub(old, new, text, count=1, flags=re.M)

    return edit


#: (case, file edited, edit, file named in the error, field named in the error)
CASES: list[tuple[str, str, Callable[[str], str], str, str]] = [
    ("syntax error", "cell.toml", _sub(r"^\[cell\]", "[cell"), "cell.toml", ""),
    # An unknown field is named by its table, the problem names the field itself.
    ("unknown field", "cell.toml", _sub(r'^id = "bf"', 'id = "bf"\ncolour = 3'), "cell.toml",
     "cell"),
    ("wrong type", "cell.toml", _sub(r"^heartbeat_period_s = 0.2", 'heartbeat_period_s = "x"'),
     "cell.toml", "launcher.heartbeat_period_s"),
    ("out of range", "cell.toml", _sub(r"^heartbeat_period_s = 0.2", "heartbeat_period_s = -1"),
     "cell.toml", "launcher.heartbeat_period_s"),
    ("unknown kind", "cell.toml", _sub(r'^kind = "health_monitor"', 'kind = "monitor"'),
     "cell.toml", "services.mon.kind"),
    ("service setting of the wrong type", "cell.toml",
     _sub(r'^kind = "health_monitor"', 'kind = "health_monitor"\npublish_period_s = "soon"'),
     "cell.toml", "services.mon.publish_period_s"),
    ("referenced file missing", "cell.toml", _sub(r'^config = "safety.toml"', 'config = "no.toml"'),
     "no.toml", ""),
    ("safety: wrong type", "safety.toml",
     _sub(r"^skeletons_max_age_s = .*", 'skeletons_max_age_s = "fast"'),
     "safety.toml", "freshness.skeletons_max_age_s"),
    ("safety: out of range", "safety.toml",
     _sub(r"^skeletons_max_age_s = .*", "skeletons_max_age_s = -0.1"),
     "safety.toml", "freshness.skeletons_max_age_s"),
    ("safety: unknown field", "safety.toml",
     _sub(r"^skeletons_max_age_s = ", "stale_after = 3\nskeletons_max_age_s = "),
     "safety.toml", "freshness"),
    ("safety: syntax error", "safety.toml", _sub(r"^\[freshness\]", "[freshness"),
     "safety.toml", ""),
    ("robot: wrong type", "robots/arm.toml", _sub(r"^name = .*", "name = 5"),
     "robots/arm.toml", "name"),
]  # fmt: skip


def _children_of(folder: Path) -> list[str]:
    """Command lines of live processes that refer to ``folder`` (a cell's services)."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if str(folder) in cmd:
            found.append(cmd)
    return found


def _write_cell(tmp: Path) -> dict[str, Path]:
    (tmp / "robots").mkdir()
    files = {
        "cell.toml": tmp / "cell.toml",
        "safety.toml": tmp / "safety.toml",
        "robots/arm.toml": tmp / "robots/arm.toml",
    }
    files["cell.toml"].write_text(_cell(free_port()))
    files["safety.toml"].write_text((CONFIGS_DIR / "safety.toml").read_text())
    files["robots/arm.toml"].write_text((CONFIGS_DIR / "robots/lrmate200ib_opw.toml").read_text())
    return files


def _one_line(stderr: str, command: str, file: Path, field: str) -> None:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one line, got:\n{stderr}"
    where = f"{file}:{field}: " if field else f"{file}: "
    assert lines[0].startswith(f"hricell {command}: {where}"), lines[0]
    assert "Traceback" not in stderr


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("case", "edited", "edit", "named", "field"), CASES, ids=[c[0] for c in CASES]
)
def test_launch_refuses_a_broken_file_and_starts_nothing(
    tmp_path: Path, case: str, edited: str, edit: Callable[[str], str], named: str, field: str
) -> None:
    files = _write_cell(tmp_path)
    files[edited].write_text(edit(files[edited].read_text()))
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "launch", "--config", str(files["cell.toml"]),
         "--host", "a", "--duration", "20"],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=100,
    )  # fmt: skip
    assert r.returncode == 2, (case, r.stderr[-2000:])
    _one_line(r.stderr, "launch", tmp_path / named, field)
    assert _children_of(tmp_path) == []


@pytest.mark.timeout(120)
@pytest.mark.parametrize("edited", ["safety.toml", "robots/arm.toml"])
def test_launch_without_warm_up_still_checks_referenced_files_first(
    tmp_path: Path, edited: str
) -> None:
    # The warm-up happened to load the referenced files; the preflight does it anyway.
    files = _write_cell(tmp_path)
    files[edited].write_text(files[edited].read_text() + "\n[[[broken\n")
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "launch", "--config", str(files["cell.toml"]),
         "--host", "a", "--duration", "20", "--no-warm-up"],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=100,
    )  # fmt: skip
    assert r.returncode == 2, r.stderr[-2000:]
    _one_line(r.stderr, "launch", tmp_path / edited, "")
    assert "referred to by services." in r.stderr
    assert _children_of(tmp_path) == []


#: (case, edit of configs/demo.toml, field named in the error)
DEMO_CASES: list[tuple[str, Callable[[str], str], str]] = [
    ("syntax error", _sub(r"^\[cell\]", "[cell"), ""),
    ("wrong type", _sub(r"^heartbeat_period_s = .*", 'heartbeat_period_s = "x"'),
     "launcher.heartbeat_period_s"),
    ("out of range", _sub(r"^queue_depth = .*", "queue_depth = -4"), "bus.queue_depth"),
    ("unknown field", _sub(r"^\[cell\]", "[cell]\ncolour = 3"), "cell"),
    ("service setting out of range", _sub(r"^publish_period_s = .*", "publish_period_s = -1"),
     "services.health_monitor.publish_period_s"),
]  # fmt: skip


@pytest.mark.timeout(120)
@pytest.mark.parametrize(("case", "edit", "field"), DEMO_CASES, ids=[c[0] for c in DEMO_CASES])
def test_demo_refuses_a_broken_config_and_starts_nothing(
    tmp_path: Path, case: str, edit: Callable[[str], str], field: str
) -> None:
    demo = tmp_path / "demo.toml"
    demo.write_text(edit((CONFIGS_DIR / "demo.toml").read_text()))
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "demo", "--config", str(demo), "--duration", "5",
         "--out", str(tmp_path / "out")],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=100,
    )  # fmt: skip
    assert r.returncode == 2, (case, r.stderr[-2000:])
    _one_line(r.stderr, "demo", demo, field)
    assert _children_of(tmp_path) == []


def test_missing_config_files_are_one_line(tmp_path: Path) -> None:
    for command in (
        ["launch", "--host", "a"],
        ["demo", "--duration", "1", "--out", str(tmp_path / "demo")],
    ):
        r = subprocess.run(
            [sys.executable, "-m", "tools.cli", command[0], "--config",
             str(tmp_path / "absent.toml"), *command[1:]],
            cwd=REPO_ROOT, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert r.returncode == 2
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and str(tmp_path / "absent.toml") in lines[0], r.stderr


def _doc(**over: object) -> str:
    doc: dict[str, object] = {"schema": SCHEMA, "kind": "registration", "result": {"a": 1}}
    doc.update(over)
    return json.dumps(doc)


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ("{not json", ": not JSON"),
        ("[1, 2]", ": a list, expected a JSON object"),
        ('"x"', ": a str, expected a JSON object"),
        (_doc(schema="hricell.calibration/9"), ":schema: 'hricell.calibration/9'"),
        (_doc(kind="intrinsics"), ":kind: 'intrinsics', expected 'registration'"),
        (_doc(result=None), ":result: None, expected an object"),
        (_doc(result=[1, 2]), ":result: [1, 2], expected an object"),
        ("\udcff", ": cannot read"),
    ],
)
def test_bad_calibration_files_name_the_file_and_field(
    tmp_path: Path, text: str, where: str
) -> None:
    path = tmp_path / "cal.json"
    if text == "\udcff":
        path.write_bytes(b"\xff\xfe\x00")
    else:
        path.write_text(text)
    with pytest.raises(CalibrationError) as info:
        read_calibration(path, "registration")
    assert str(info.value).startswith(f"{path}{where}"), str(info.value)
    with pytest.raises(CalibrationError, match="no such calibration file"):
        read_calibration(tmp_path / "absent.json", "registration")
