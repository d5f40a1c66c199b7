"""Fixtures of the service tests."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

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
