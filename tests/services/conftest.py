"""Fixtures of the service tests."""

from __future__ import annotations

import re
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

from configs import CONFIGS_DIR
from services import registry

PLUGIN_SRC = Path(__file__).resolve().parents[1] / "data" / "plugins" / "hricell_toy"


@pytest.fixture
def plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """The plug-in package installed: its module and a dist-info with entry points on
    ``sys.path``, as ``pip install`` leaves them."""
    site = tmp_path / "site"
    shutil.copytree(PLUGIN_SRC, site / "hricell_toy")
    info = site / "hricell_toy-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: hricell-toy\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[hricell.drivers]\ntoy = hricell_toy:ToyDriver\n\n"
        "[hricell.services]\ntoy = hricell_toy:KIND\n\n"
        "[hricell.cameras]\ntoy_camera = hricell_toy:ToyCamera\n"
    )
    monkeypatch.syspath_prepend(str(site))
    registry.all_kinds.cache_clear()
    yield site
    registry.all_kinds.cache_clear()


def shipped_cell(
    name: str, folder: Path, port: int, default_port: int, shared_data: Path, **replace: str
) -> Path:
    """The shipped ``configs/<name>`` in ``folder``, its router on ``port`` instead of
    ``default_port``, its recordings read from ``shared_data``, each ``replace`` key's
    text by its value; with the UR5e and its safety config beside it. Its path."""
    text = (CONFIGS_DIR / name).read_text()
    text = text.replace(f"tcp/127.0.0.1:{default_port}", f"tcp/127.0.0.1:{port}")
    text = re.sub(r'file = "[^"]*/shared/data/', f'file = "{shared_data}/', text)
    for old, new in replace.items():
        text = text.replace(old, new)
    (folder / "robots").mkdir(exist_ok=True)
    shutil.copy(CONFIGS_DIR / "robots/ur5e.toml", folder / "robots/ur5e.toml")
    shutil.copy(CONFIGS_DIR / "ur_safety.toml", folder / "ur_safety.toml")
    cfg = folder / name
    cfg.write_text(text)
    return cfg
