"""The warm-up never keeps a cell from starting: cells with no simulator, with a
simulator without cameras, or whose trackers name no robot, warm what they can."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from services.cellconfig import load_cell_config
from tools.warm_up import warm_up

from .conftest import copy_robot

CELL = """
[cell]
id = "w"
[[hosts]]
name = "a"
services = {services}
[hosts.router]
listen = ["tcp/127.0.0.1:1"]
{tables}
"""


@pytest.mark.parametrize(
    ("services", "tables"),
    [
        # A simulator without cameras: its controller and kinematics alone.
        ('["sim"]', '[services.sim]\nrobot = "robots/arm.toml"\ncameras = []\n'),
        # A real camera's tracker (no simulator), no robot in view: nothing to render.
        (
            '["skeleton"]',
            '[services.skeleton]\nrobot = ""\n[services.skeleton.camera]\nname = "front"\n',
        ),
    ],
)
def test_the_warm_up_of_an_unusual_cell_returns(
    tmp_path: Path, write_config: Callable[..., Path], services: str, tables: str
) -> None:
    copy_robot(tmp_path)
    path = write_config(CELL.format(services=services, tables=tables))
    assert warm_up(load_cell_config(path), path.parent) >= 0.0
