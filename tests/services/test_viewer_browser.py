"""The 3D viewer in a real browser: a short simulated run (router, simulator and viewer
as processes over zenoh), headless Chromium opens the viewer's page, the scene holds the
robot's and a person's meshes, and a screenshot shows both (written into the test's
temporary folder, which pytest keeps for the last runs, for a human to look at)."""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from bus import ZenohBus
from bus.messages import Heartbeat

from ..cells import cell_toml
from ..conftest import copy_robot, free_port, launched_cell, wait_until
from .browser import CHROMIUM, HeadlessChromium

SCENE = """(() => {
  const count = (name) => {
    const root = viewer.scene.getObjectByName(name);
    let n = 0;
    if (root) root.traverse((o) => { if (o.isMesh) n += 1; });
    return n;
  };
  return JSON.stringify({robot: count("robot"), people: count("people"), table: count("table")});
})()"""


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (make setup installs it)")
@pytest.mark.timeout(180)
def test_the_viewer_shows_the_robot_and_a_person_in_a_real_browser(
    tmp_path: Path,
    port: int,
    write_config: Callable[..., Path],
    client_bus: Callable[[str, str], ZenohBus],
) -> None:
    endpoint = f"tcp/127.0.0.1:{port}"
    copy_robot(tmp_path)
    services = {
        "sim": """
            robot = "robots/arm.toml"
            [services.sim.controller]
            require_override = false
            [[services.sim.people]]
            start_xy_m = [1.6, 0.6]
            end_xy_m = [1.5, 0.6]
            speed_m_s = 0.05
            [[services.sim.cameras]]
            name = "tiny"
            render_rgb = false
            depth = { width = 80, height = 60, fx = 72.5, fy = 72.5, cx = 39.5, cy = 29.5 }
        """,
        "viewer": """
            kind = "viewer"
            robot = "robots/arm.toml"
            skeletons_stream = "sim/truth/skeletons"
        """,
    }
    cfg = write_config(cell_toml("vw", endpoint, services, heartbeat_period_s=0.2))
    with launched_cell(cfg, tmp_path / "logs"):
        bus = client_bus("vw", endpoint)
        details: dict[str, str] = {}
        bus.subscribe(
            bus.key("health/viewer"), Heartbeat, lambda _k, m: details.__setitem__("d", m.detail)
        )
        wait_until(lambda: "people" in details.get("d", ""), 60, "the viewer's heartbeat")
        url = re.search(r"(http://127\.0\.0\.1:\d+/static/)", details["d"])
        assert url, details
        with HeadlessChromium(free_port()) as browser:
            browser.open(url.group(1))
            counts: dict[str, int] = {}

            def scene_ready() -> bool:
                try:
                    counts.update(json.loads(browser.evaluate(SCENE)))
                except RuntimeError:  # the page's script is not there yet
                    return False
                return counts["robot"] >= 20 and counts["people"] >= 10

            wait_until(scene_ready, 60, "the robot and a person in the browser's scene")
            time.sleep(1.0)  # a few more frames rendered
            # In the test's own folder (pytest keeps the last runs' for a human to look at).
            png = browser.screenshot(tmp_path / "viewer.png")
        image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
        h, s = hsv[..., 0].astype(int), hsv[..., 1].astype(int)
        yellow = ((h > 18) & (h < 35) & (s > 120)).sum()  # the robot (0xF0C800)
        person = ((h < 10) & (s > 120)).sum()  # the person (0xD05A3C, red-orange)
        assert yellow > 500 and person > 200, (counts, yellow, person)
