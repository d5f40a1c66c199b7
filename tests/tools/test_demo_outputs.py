"""A demo never destroys the last run's results: a config it refuses leaves the output
folder as it was, and a run that starts keeps the last one in ``previous/``."""

from __future__ import annotations

from pathlib import Path

import pytest

from bus import ConfigError
from configs import CONFIGS_DIR
from tools.demo.command import RUN_OUTPUTS, _prepare

DEMO = CONFIGS_DIR / "demo.toml"


def _last_run(out: Path) -> dict[str, bytes]:
    out.mkdir(parents=True)
    files = {"recording.mcap": b"mcap", "report.json": b"{}", "cell.toml": b"# last"}
    for name, data in files.items():
        (out / name).write_bytes(data)
    (out / "logs").mkdir()
    (out / "logs" / "sim.log").write_bytes(b"log")
    (out / "notes.txt").write_bytes(b"the user's own file")
    return files


def _snapshot(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in out.rglob("*") if p.is_file()}


def test_a_config_the_demo_refuses_leaves_the_last_run_alone(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    _last_run(out)
    before = _snapshot(out)
    with pytest.raises(ConfigError, match="no such file"):
        _prepare(tmp_path / "absent.toml", out, viewer=False)
    broken = tmp_path / "broken.toml"
    broken.write_text(DEMO.read_text().replace("seed = 7", "seed = 'seven'"))
    with pytest.raises(ConfigError) as exc:
        _prepare(broken, out, viewer=False)
    assert exc.value.file == str(broken)  # the person's file is named, not the copy
    assert _snapshot(out) == before


def test_a_run_that_starts_keeps_the_last_one_beside_it(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    files = _last_run(out)
    cell_path, cell, _claim = _prepare(DEMO, out, viewer=False)
    assert cell_path == out / "cell.toml" and cell.path == str(cell_path)
    previous = out / "previous"
    for name, data in files.items():
        assert (previous / name).read_bytes() == data
    assert (previous / "logs" / "sim.log").read_bytes() == b"log"
    assert (out / "notes.txt").read_bytes() == b"the user's own file"  # not the demo's
    assert not (out / "recording.mcap").exists()
    # The run after keeps this one; the one before it goes.
    (out / "report.json").write_bytes(b'{"run": 2}')
    _prepare(DEMO, out, viewer=False)
    assert (previous / "report.json").read_bytes() == b'{"run": 2}'
    assert set(RUN_OUTPUTS) >= {p.name for p in previous.iterdir()}
