"""Real parts on the table from the realistic simulated depth camera: position within
1 cm and yaw within 5 degrees of the simulator's truth (the issue's goal)."""

from __future__ import annotations

import numpy as np

from ar_overlay.config import FixedBox
from ar_overlay.real_parts import RealPartDetector
from configs import CONFIGS_DIR
from sim.controller import ControllerSettings
from sim.engine import CellSim
from sim.run import run
from sim.scene import BoxSpec, CameraSpec, SimSettings

CUBE = (0.05, 0.05, 0.05)
PARTS = (
    BoxSpec(name="a", center_m=(0.40, 0.25, 0.125), size_m=CUBE, yaw_rad=0.3, material=5),
    BoxSpec(name="b", center_m=(0.52, 0.10, 0.125), size_m=CUBE, yaw_rad=1.2, material=5),
    BoxSpec(name="c", center_m=(0.35, -0.05, 0.115), size_m=(0.08, 0.04, 0.03), material=5),
)


def test_parts_on_the_table_within_1_cm_and_5_degrees() -> None:
    cam = CameraSpec(
        name="top", look_from_m=(0.9, 0.6, 1.3), look_at_m=(0.45, 0.1, 0.1), effects="realistic"
    )
    settings = SimSettings(
        cameras=(cam,),
        parts=PARTS,
        cycle=False,
        seed=3,
        controller=ControllerSettings(require_override=False),
    )
    sim = CellSim(settings, CONFIGS_DIR)
    table = FixedBox(name="table", center_m=settings.table.center_m, size_m=settings.table.size_m)
    detector = RealPartDetector(cam.depth, cam.base_T_depth(), table)
    frames = [o.msg for o in run(sim, 0.5) or [] if o.stream == "camera/top/depth"]
    errors = []
    for msg in frames:
        depth = np.frombuffer(msg.data, "<u2").reshape(480, 640) / 1000.0
        found = detector.detect(depth)
        assert len(found) == len(PARTS), [p.position_m for p in found]
        for spec in PARTS:
            best = min(found, key=lambda p: np.linalg.norm(p.position_m - spec.center_m))
            dyaw = (best.yaw_rad - spec.yaw_rad) % (np.pi / 2)
            dyaw = min(dyaw, np.pi / 2 - dyaw)
            errors.append((np.linalg.norm(best.position_m - spec.center_m), np.degrees(dyaw)))
    pos, yaw = np.array(errors).T
    print(f"real parts: position error max {pos.max() * 1000:.1f} mm, yaw max {yaw.max():.2f} deg")
    assert pos.max() < 0.01, pos.max()
    assert yaw.max() < 5.0, yaw.max()
