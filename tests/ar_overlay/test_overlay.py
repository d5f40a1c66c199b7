"""The overlay on the ideal simulator: a part's pixels fall where its projection says,
and are hidden where a person stands in front of it."""

from __future__ import annotations

import cv2
import numpy as np

from ar_overlay.geometry import Box
from ar_overlay.overlay import DrawnPart, OverlayRenderer
from configs import CONFIGS_DIR
from kinematics.transforms import apply_transform, invert_transform
from sensors.pinhole import project
from sim.controller import ControllerSettings
from sim.engine import CellSim
from sim.run import run
from sim.scene import CameraSpec, PersonSpec, SimSettings

CAM = CameraSpec(name="c", look_from_m=(2.6, 0.0, 1.4), look_at_m=(0.5, 0.0, 0.6))


def _frame(people: tuple[PersonSpec, ...]) -> tuple[np.ndarray, np.ndarray, CellSim]:
    sim = CellSim(
        SimSettings(
            cameras=(CAM,),
            people=people,
            cycle=False,
            controller=ControllerSettings(require_override=False),
        ),
        CONFIGS_DIR,
    )
    rgb = depth = None
    for o in run(sim, 0.1) or []:
        if o.stream == "camera/c/rgb":
            rgb = np.frombuffer(o.msg.data, np.uint8).reshape(480, 640, 3).copy()
        if o.stream == "camera/c/depth":
            depth = np.frombuffer(o.msg.data, "<u2").reshape(480, 640) / 1000.0
    assert rgb is not None and depth is not None
    return rgb, depth, sim


def _renderer() -> OverlayRenderer:
    rgb_T_depth = CAM.rgb_from_depth().matrix()
    rgb_T_base = rgb_T_depth @ invert_transform(CAM.base_T_depth())
    return OverlayRenderer(CAM.rgb, rgb_T_base, CAM.depth, rgb_T_depth)


def _part() -> Box:
    t = np.eye(4)
    t[:3, 3] = (1.2, 0.0, 0.9)  # between the camera and the robot, in the air
    return Box(t, np.array([0.05, 0.05, 0.05]))


def test_part_pixels_fall_where_the_projection_says() -> None:
    rgb, depth, _ = _frame(())
    r = _renderer()
    box = _part()
    drawn = r.draw_parts(rgb, [DrawnPart(box, (255, 0, 255))], r.depth_in_rgb(depth))
    # The silhouette the projection gives: the convex hull of the projected corners.
    u, v = project(CAM.rgb, apply_transform(r.rgb_T_base, box.corners()))
    hull = cv2.convexHull(np.stack([u, v], axis=1).astype(np.float32))
    expected = np.zeros((480, 640), np.uint8)
    cv2.fillPoly(expected, [np.round(hull * 16).astype(np.int32)], 1, shift=4)
    ys, xs = np.nonzero(drawn)
    ey, ex = np.nonzero(expected)
    assert len(ys) > 200
    assert abs(xs.mean() - ex.mean()) < 1.0 and abs(ys.mean() - ey.mean()) < 1.0
    iou = (drawn & expected.astype(bool)).sum() / (drawn | expected.astype(bool)).sum()
    assert iou > 0.9, iou


def test_a_person_in_front_hides_the_part() -> None:
    # The person stands between the camera (x = 2.6) and the part (x = 1.2).
    person = PersonSpec(start_xy_m=(1.8, 0.0), end_xy_m=(1.8, 0.01), speed_m_s=0.01)
    rgb, depth, _ = _frame((person,))
    r = _renderer()
    drawn_behind = r.draw_parts(
        rgb.copy(), [DrawnPart(_part(), (255, 0, 255))], r.depth_in_rgb(depth)
    )
    clear_rgb, clear_depth, _ = _frame(())
    drawn_clear = r.draw_parts(
        clear_rgb, [DrawnPart(_part(), (255, 0, 255))], r.depth_in_rgb(clear_depth)
    )
    assert drawn_clear.sum() > 200
    assert drawn_behind.sum() < 0.2 * drawn_clear.sum()
