"""``hricell bench sim``: render time of a 640x480 depth frame with the arm and two people,
against casting every pixel against every solid (the naive baseline) in the same run."""

from __future__ import annotations

import time

import numpy as np

from configs import CONFIGS_DIR
from sim.controller import ControllerSettings
from sim.depth_effects import apply_depth_effects, measured_depth_mm, to_depth_mm
from sim.engine import CellSim
from sim.scene import CameraSpec, PersonSpec, SimSettings
from sim.sim_camera import SimCamera
from tools.bench.framework import BenchOptions, BenchReport, Goal, Metric
from tools.bench.raycast_evaluate import RESOLUTION, compare_with_open3d

__all__ = ["run"]

CONFIGS = CONFIGS_DIR


def _open3d(report: BenchReport, cam: SimCamera, frames: list[np.ndarray]) -> None:
    """The moving solids of the sampled frames through open3d's RaycastingScene."""
    try:
        c = compare_with_open3d(cam.depth_rc, cam.depth_T_base, frames)
    except ImportError as exc:  # open3d is the bench extra's
        report.add(Metric("sim.raycast_open3d_skipped", 1.0, "flag", note=f"open3d: {exc}"))
        return
    report.add(
        Metric(
            "sim.moving_solids_ms",
            c.ours_ms,
            "ms",
            note=f"the {c.solids} moving solids of a frame (640x480, median of {c.frames} "
            f"frames), the simulator's culled analytic render; baseline open3d's "
            f"RaycastingScene: meshed at {RESOLUTION} segments, scene built and every pixel "
            f"cast (the cast alone {c.open3d_cast_ms:.2f} ms); its depth off by "
            f"{c.depth_error_median_m * 1e3:.2f} mm median, {c.depth_error_p99_m * 1e3:.1f} mm "
            f"p99, {c.pixels_disagree * 100:.2f} % of pixels hit on one side only",
            baseline=c.open3d_ms,
        )
    )


def run(report: BenchReport, opts: BenchOptions) -> None:
    """Add the simulator metrics to ``report``."""
    quick = opts.quick
    settings = SimSettings(
        controller=ControllerSettings(require_override=False),
        cameras=(CameraSpec(name="cam", effects="realistic", render_rgb=False),),
        # Two people close to the robot, where they cover the most pixels.
        people=(
            PersonSpec(start_xy_m=(2.5, 0.3), end_xy_m=(0.7, 0.3), speed_m_s=1.2, pause_s=1.0),
            PersonSpec(start_xy_m=(2.0, -0.6), end_xy_m=(0.9, -0.5), speed_m_s=0.8, track_id=2),
        ),
    )
    sim = CellSim(settings, CONFIGS)
    cam = sim.cameras[0]
    frames = 60 if quick else 300
    sim.advance(sim.start_ns + int(1.5e9))  # people walk in; kernels compile
    culled = full = effects = fresh = 0.0
    t_s = 1.5
    sampled: list[np.ndarray] = []
    # The baseline's metres kernel is not the simulator's: compiled (or loaded) first.
    apply_depth_effects(cam.depth_rc.empty(), cam.spec.depth_effects(), sim.rng)

    for i in range(frames):
        t_s += 1 / 30
        solids, _ = sim._dynamic_solids(t_s)
        t0 = time.perf_counter()
        buf = cam.depth_rc.render(
            solids, cam.depth_T_base, onto=cam.static_depth.copy_into(cam.scratch_depth)
        )
        t1 = time.perf_counter()
        measured_depth_mm(buf, cam.spec.depth_effects(), sim.rng, sim.noise_pool)
        t2 = time.perf_counter()
        culled += t1 - t0
        effects += t2 - t1
        # Baseline: a fresh draw of the frame's normals, then the metres -> mm pass.
        t0 = time.perf_counter()
        to_depth_mm(apply_depth_effects(buf, cam.spec.depth_effects(), sim.rng))
        fresh += time.perf_counter() - t0
        if i % 10 == 0:  # the baseline is slow: sample it
            sampled.append(solids.copy())
            t0 = time.perf_counter()
            cam.depth_rc.render(
                solids,
                cam.depth_T_base,
                onto=cam.static_depth.copy_into(cam.scratch_depth),
                cull=False,
            )
            full += (time.perf_counter() - t0) * 10
    ms = culled / frames * 1e3
    base_ms = full / frames * 1e3
    report.add(
        Metric(
            "sim.render_ms_per_frame",
            ms,
            "ms",
            goal=Goal(5.0),
            note=f"arm + 2 people + markers + parts, {len(solids)} solids, {frames} frames; "
            "baseline every pixel x every solid",
            baseline=base_ms,
        )
    )
    report.add(
        Metric("sim.render_naive_ms_per_frame", base_ms, "ms", note="every pixel x every solid")
    )
    report.add(Metric("sim.render_speedup", base_ms / ms, "ratio"))
    _open3d(report, cam, sampled)
    report.add(
        Metric(
            "sim.depth_effects_ms_per_frame",
            effects / frames * 1e3,
            "ms",
            note="realistic depth model to the uint16 mm image, one pass, pooled normals; "
            "baseline fresh normals each frame, then metres -> mm",
            baseline=fresh / frames * 1e3,
        )
    )
