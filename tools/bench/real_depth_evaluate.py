"""The skeleton tracker on real depth frames (the URFD falls recordings in
../shared/data): the floor found in the frames, the person found and followed."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from perception.skeleton.core import SkeletonCore, TrackerSettings
from sensors.pinhole import Intrinsics

__all__ = [
    "URFD_K",
    "WALKING_FRAMES",
    "RealDepthResult",
    "floor_frame",
    "load_urfd",
    "run_on_real",
]

Array = NDArray[np.float64]

WALKING_FRAMES = 60
URFD_K = Intrinsics(width=640, height=480, fx=580.0, fy=580.0, cx=320.0, cy=240.0)


def load_urfd(folder: Path) -> list[Array]:
    """The URFD fall-01 camera-0 depth frames, metres (``depth_mm = 6000 P / 65535``)."""
    import cv2

    paths = sorted((folder / "depth").glob("fall-01-cam0-d-*.png"))
    return [cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(float) * 6.0 / 65535 for p in paths]


def floor_frame(depth_m: Array, k: Intrinsics) -> Array:
    """``base_T_depth`` of a camera from the floor in ``depth_m`` (RANSAC plane, open3d):
    z up from the floor, x along the view on the floor, origin under the camera."""
    import open3d as o3d

    v, u = np.mgrid[0 : k.height : 2, 0 : k.width : 2]
    z = depth_m[::2, ::2]
    sel = (z > 0) & (v > k.height * 0.55)
    pts = np.stack([(u[sel] - k.cx) * z[sel] / k.fx, (v[sel] - k.cy) * z[sel] / k.fy, z[sel]], 1)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    o3d.utility.random.seed(0)  # RANSAC: the same floor (and figures) every run
    plane, _ = pcd.segment_plane(0.03, 3, 200)
    a, b, c, d = plane
    n = np.array([a, b, c])
    if n[1] > 0:  # the normal must point up, i.e. against the camera's y (down)
        n, d = -n, -d
    scale = np.linalg.norm(n)
    n, d = n / scale, d / scale
    height = d  # camera (origin) to the plane: n . 0 + d
    fwd = np.array([0.0, 0.0, 1.0]) - n * n[2]
    fwd /= np.linalg.norm(fwd)
    left = np.cross(n, fwd)
    depth_T_base = np.eye(4)
    rot = np.stack([fwd, left, n], axis=1)  # base axes in the camera frame
    depth_T_base[:3, :3] = rot
    depth_T_base[:3, 3] = -n * height
    base_T_depth: Array = np.linalg.inv(depth_T_base).astype(float)
    return base_T_depth


@dataclass
class RealDepthResult:
    """The tracker on real depth frames."""

    frames: int
    detected: int
    plausible: int
    bone_cv: dict[str, float]
    camera_height_m: float
    ms_per_frame: float
    events: int = 0
    events_walking: int = 0


def run_on_real(folder: Path, settings: TrackerSettings | None = None) -> RealDepthResult:
    """Track the person walking in URFD fall-01 (no robot). The background is the
    per-pixel median of the whole sequence (a loaded empty-room model: the person
    covers any pixel only a short part of the time); the floor gives the frame."""
    import time

    from tools.track.run import median_background

    frames = load_urfd(folder)
    bg = median_background([(0, d) for d in frames])
    base_T_depth = floor_frame(bg, URFD_K)
    core = SkeletonCore(URFD_K, base_T_depth, settings)
    core.background.load(bg)
    detected = plausible = events = walking = 0
    bones: dict[str, list[float]] = {}
    pairs = (
        ("spine_shoulder", "head"),
        ("spine_base", "spine_shoulder"),
        ("shoulder_left", "elbow_left"),
        ("shoulder_right", "elbow_right"),
        ("hip_left", "knee_left"),
        ("hip_right", "knee_right"),
        ("knee_left", "ankle_left"),
        ("knee_right", "ankle_right"),
    )
    t0 = time.perf_counter()
    for i, d in enumerate(frames):
        fr = core.step(33_333_333 * (i + 1), d)
        events += len(fr.events)
        walking += len(fr.events) if i < WALKING_FRAMES else 0
        if not fr.people:
            continue
        detected += 1
        p = max(fr.people, key=lambda q: float(q.confidence.mean()))
        if p.joint("head")[2] > p.joint("neck")[2] > p.joint("spine_mid")[2]:
            plausible += 1
        for a, b in pairs:
            bones.setdefault(f"{a}-{b}", []).append(float(np.linalg.norm(p.joint(a) - p.joint(b))))
    ms = (time.perf_counter() - t0) / len(frames) * 1e3
    cv = {k: float(np.std(v) / np.mean(v)) for k, v in bones.items()}
    return RealDepthResult(
        len(frames), detected, plausible, cv, float(base_T_depth[2, 3]), ms, events, walking
    )
