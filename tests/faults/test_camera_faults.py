"""A camera that freezes, goes silent, or sends stamps that go back (issue 12).

A real cell in three processes (simulator, skeleton tracker, supervisor) whose depth
camera is realistic (noise: a real camera never repeats a frame bit for bit) and, by
its ``timing`` faults, repeats its last frame for 2 s, sends nothing for 2 s, and
stamps its frames 1 s early for 2 s. Each fault must be detected, counted (the
tracker's heartbeat), treated as stale (the supervisor stops the robot at the
skeletons' deadline), and the cell must resume by itself once the frames are good.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from bus import ZenohBus
from bus.messages import Heartbeat, Skeletons, SpeedOverride
from configs import CONFIGS_DIR

from ..cells import cell_toml
from ..conftest import copy_robot, launched_cell, wait_until

# A whole cell judged on its story or timing: not beside other tests (make test).
pytestmark = pytest.mark.alone

MAX_AGE_S = 0.3  # freshness.skeletons_max_age_s of the test's safety config


def _phases(overrides: list[SpeedOverride]) -> list[tuple[str, SpeedOverride]]:
    """Runs of ``moving`` / ``stale`` overrides, each with its first override."""
    out: list[tuple[str, SpeedOverride]] = []
    for o in overrides:
        if o.stop and "skeletons stale" in o.reason:
            kind = "stale"
        elif not o.stop and o.scale > 0.0:
            kind = "moving"
        else:
            continue
        if not out or out[-1][0] != kind:
            out.append((kind, o))
    return out


@pytest.mark.timeout(420)
def test_frozen_silent_and_backward_cameras_stop_the_robot_until_frames_are_good(
    tmp_path: Path,
    port: int,
    write_config: Callable[..., Path],
    client_bus: Callable[[str, str], ZenohBus],
) -> None:
    endpoint = f"tcp/127.0.0.1:{port}"
    copy_robot(tmp_path)
    # Freshness 0.3 s (T_r to match): a busy machine's jitter must not add stale
    # stops of its own between the faults.
    safety = (CONFIGS_DIR / "safety.toml").read_text()
    for a, b in (
        ("skeletons_max_age_s = 0.1", f"skeletons_max_age_s = {MAX_AGE_S}"),
        ("reaction_time_s = 0.15", "reaction_time_s = 0.45"),
    ):
        assert a in safety
        safety = safety.replace(a, b)
    (tmp_path / "safety.toml").write_text(safety)
    camera = """
        name = "front"
        look_from_m = [-0.8, 0.0, 1.6]
        look_at_m = [2.0, 0.0, 0.9]
        fps = 15.0
        depth = { width = 160, height = 120, fx = 145.0, fy = 145.0, cx = 79.5, cy = 59.5 }
    """
    services = {
        "sim": f"""
            robot = "robots/arm.toml"
            [[services.sim.cameras]]
            {camera}
            effects = "realistic"
            render_rgb = false
            [services.sim.cameras.timing]
            frozen_s = [[5.0, 7.0]]
            blackout_s = [[9.0, 11.0]]
            stamp_back_s = [[13.0, 15.0]]
            stamp_back_by_s = 1.0
        """,
        "skeleton": f"""
            robot = "robots/arm.toml"
            [services.skeleton.camera]
            {camera}
        """,
        "safety": """
            kind = "safety_supervisor"
            robot = "robots/arm.toml"
            config = "safety.toml"
        """,
    }
    cfg = write_config(cell_toml("cf", endpoint, services, heartbeat_period_s=0.2))
    with launched_cell(cfg, tmp_path / "logs"):
        bus = client_bus("cf", endpoint)
        overrides: list[SpeedOverride] = []
        details: list[str] = []
        skeleton_rejects: list[int] = [0]
        stamps: list[int] = []
        bus.subscribe(
            bus.key("safety/speed_override"), SpeedOverride, lambda _k, m: overrides.append(m)
        )
        bus.subscribe(
            bus.key("human/skeletons"), Skeletons, lambda _k, m: stamps.append(m.stamp_ns)
        )

        def on_beat(_k: str, hb: Heartbeat) -> None:
            if hb.service == "skeleton":
                details.append(hb.detail)
                skeleton_rejects[0] = sum(hb.rejected.values())

        bus.subscribe(bus.key("health/*"), Heartbeat, on_beat)
        # The launcher first compiles the kernels (a minute on a fresh clone).
        wait_until(lambda: len(_phases(overrides)) >= 1, 240, "the cell running")
        # Every fault window stops the robot and it resumes after each one.
        wait_until(
            lambda: [k for k, _ in _phases(overrides)][-7:] == ["moving", "stale"] * 3 + ["moving"],
            90,
            "three stale stops, each followed by a resume",
        )
        time.sleep(0.5)
    phases = _phases(overrides)[-7:]
    for kind, first in phases:
        if kind == "stale":
            assert first.skeletons_stamp_ns is not None
            deadline = first.skeletons_stamp_ns + int(MAX_AGE_S * 1e9)
            late_ms = (first.stamp_ns - deadline) / 1e6
            print(f"stale stop {late_ms:.1f} ms after the skeletons' deadline: {first.reason}")
            assert late_ms < 1000.0
    # The frozen and the backward frames were refused and counted; the gap was seen.
    assert skeleton_rejects[0] > 20, skeleton_rejects
    assert any("frozen" in d for d in details), set(details)
    assert any("stamp went back" in d for d in details), set(details)
    assert any("dropped" in d for d in details), set(details)
    # No skeleton published during the freeze: stamps never repeat or go back.
    assert all(b > a for a, b in itertools.pairwise(stamps))
