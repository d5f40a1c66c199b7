"""The warm-up never keeps a cell from starting: cells with no simulator, with a
simulator without cameras, or whose trackers name no robot, warm what they can."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from services.cellconfig import load_cell_config
from tools.warm_up import warm_up

from ..cells import cell_toml
from ..conftest import copy_robot


@pytest.mark.parametrize(
    ("service", "table"),
    [
        # A simulator without cameras: its controller and kinematics alone.
        ("sim", 'robot = "robots/arm.toml"\ncameras = []'),
        # A real camera's tracker (no simulator), no robot in view: nothing to render.
        ("skeleton", 'robot = ""\n[services.skeleton.camera]\nname = "front"'),
    ],
    ids=["sim-without-cameras", "skeleton-without-robot"],
)
def test_the_warm_up_of_an_unusual_cell_returns(
    tmp_path: Path, write_config: Callable[..., Path], service: str, table: str
) -> None:
    copy_robot(tmp_path)
    path = write_config(cell_toml("w", "tcp/127.0.0.1:1", {service: table}))
    assert warm_up(load_cell_config(path), path.parent) >= 0.0
