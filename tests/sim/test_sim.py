"""The cell simulator: analytic depth, the noise model, the controller's limits and
braking, determinism, culling, ground truth."""

from __future__ import annotations

import math
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest

from bus import Codec
from bus.messages import RawImage
from configs import CONFIGS_DIR
from sensors.pinhole import Intrinsics, pixel_rays
from sim.controller import ControllerSettings, Move, RobotController
from sim.depth_effects import (
    IDEAL_DEPTH,
    REALISTIC_DEPTH,
    DepthEffects,
    NoisePool,
    apply_depth_effects,
    measured_depth_mm,
    to_depth_mm,
)
from sim.engine import CellSim
from sim.raycast import BOX, CAPSULE, SPHERE, Raycaster, pack
from sim.run import run
from sim.scene import CameraSpec, PersonSpec, SimSettings

K = Intrinsics(width=640, height=480, fx=580.0, fy=580.0, cx=319.5, cy=239.5)


@pytest.fixture(scope="module")
def caster() -> Raycaster:
    return Raycaster(pixel_rays(K), K.fx, K.fy, K.cx, K.cy)


def _measured_mm(
    caster: Raycaster, solids: np.ndarray, effects: DepthEffects = IDEAL_DEPTH, seed: int = 0
) -> np.ndarray:
    buf = caster.render(np.stack(solids), np.eye(4))
    return to_depth_mm(apply_depth_effects(buf, effects, np.random.default_rng(seed))).astype(float)


def test_plane_depth_matches_the_analytic_plane(caster: Raycaster) -> None:
    # A wall 2 m away, turned 30 degrees about the vertical (camera y) axis.
    yaw = math.radians(30)
    rot = np.array(
        [[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0], [-math.sin(yaw), 0, math.cos(yaw)]]
    )
    centre = np.array([0.0, 0.0, 2.0])
    wall = pack(BOX, 1, 1, centre + rot @ [0, 0, 0.05], np.array([3.0, 3.0, 0.05]), rotation=rot)
    depth = _measured_mm(caster, [wall])
    n = rot @ np.array([0.0, 0.0, -1.0])  # the face towards the camera
    rays = caster.rays
    t = (n @ centre) / (rays @ n)
    expected_mm = t * rays[..., 2] * 1000
    hit = depth > 0
    assert hit.mean() > 0.9
    assert np.abs(depth[hit] - expected_mm[hit]).max() <= 1.0


def test_sphere_depth_matches_the_analytic_sphere(caster: Raycaster) -> None:
    c, r = np.array([0.15, -0.1, 1.7]), 0.25
    depth = _measured_mm(caster, [pack(SPHERE, 2, 5, c, radius=r)])
    d = caster.rays
    b = d @ c
    h = b * b - (c @ c - r * r)
    inside = h > 0
    t = np.where(inside, b - np.sqrt(np.where(inside, h, 0)), 0)
    expected_mm = t * d[..., 2] * 1000
    hit = depth > 0
    # Same silhouette (up to pixels grazing the rim) and depth within 1 mm.
    assert abs(int(hit.sum()) - int(inside.sum())) <= 0.002 * inside.sum()
    both = hit & inside
    assert np.abs(depth[both] - expected_mm[both]).max() <= 1.0


@pytest.mark.parametrize("z_m", [1.0, 2.0, 3.0])
def test_noise_std_matches_the_model(caster: Raycaster, z_m: float) -> None:
    wall = pack(BOX, 1, 1, np.array([0, 0, z_m + 0.05]), np.array([5.0, 5.0, 0.05]))
    buf = caster.render(np.stack([wall]), np.eye(4))
    effects = DepthEffects(noise=True)
    z = apply_depth_effects(buf, effects, np.random.default_rng(1))
    centre = z[100:380, 120:520]  # near the axis, where depth is z_m exactly
    expected = effects.noise_coeff_per_m * z_m**2
    assert np.std(centre - z_m) == pytest.approx(expected, rel=0.10)


def test_pooled_noise_has_the_model_std_and_is_new_each_frame(caster: Raycaster) -> None:
    wall = pack(BOX, 1, 1, np.array([0, 0, 2.05]), np.array([5.0, 5.0, 0.05]))
    buf = caster.render(np.stack([wall]), np.eye(4))
    effects = DepthEffects(noise=True)
    rng = np.random.default_rng(4)
    pool = NoisePool(rng, K.width * K.height)
    frames = [apply_depth_effects(buf, effects, rng, pool)[100:380, 120:520] for _ in range(6)]
    expected = effects.noise_coeff_per_m * 2.0**2
    for z in frames:
        assert np.std(z - 2.0) == pytest.approx(expected, rel=0.10)
    # A pixel's noise in one frame says nothing of the next one's.
    a, b = (np.stack(frames[:-1]) - 2.0).ravel(), (np.stack(frames[1:]) - 2.0).ravel()
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.01


def test_millimetre_image_is_the_rounded_metres_in_one_pass(caster: Raycaster) -> None:
    far = pack(BOX, 1, 1, np.array([0, 0, 3.05]), np.array([9.0, 9.0, 0.05]))
    near = pack(SPHERE, 2, 9, np.array([0.1, 0.0, 1.5]), radius=0.3)
    buf = caster.render(np.stack([far, near]), np.eye(4))
    pool = NoisePool(np.random.default_rng(0), K.width * K.height)
    metres = apply_depth_effects(buf, REALISTIC_DEPTH, np.random.default_rng(7), pool)
    mm = measured_depth_mm(buf, REALISTIC_DEPTH, np.random.default_rng(7), pool)
    assert mm.dtype == np.uint16
    assert np.array_equal(mm, to_depth_mm(metres))
    assert (mm == 0).any() and (mm > 0).mean() > 0.5  # dropouts and data both


def test_a_noise_pool_refuses_a_frame_larger_than_it() -> None:
    pool = NoisePool(np.random.default_rng(0), 100, frames=2)
    with pytest.raises(ValueError, match="pool has 200"):
        pool.field((20, 20), np.random.default_rng(0))


def test_realistic_effects_drop_out_of_range_and_grazing(caster: Raycaster) -> None:
    far = pack(BOX, 1, 1, np.array([0, 0, 5.05]), np.array([9.0, 9.0, 0.05]))
    near = pack(SPHERE, 2, 5, np.array([0.0, 0.0, 1.5]), radius=0.3)
    effects = DepthEffects(range_limits=True, grazing_dropout=True, max_incidence_deg=75.0)
    buf = caster.render(np.stack([far, near]), np.eye(4))
    z = apply_depth_effects(buf, effects, np.random.default_rng(0))
    sphere = buf.object_id == 2
    assert np.all(z[~sphere] == 0)  # the wall is beyond 4.5 m
    rim = sphere & (buf.cos_incidence < math.cos(math.radians(75)))
    assert rim.any() and np.all(z[rim] == 0)
    assert np.all(z[sphere & ~rim] > 0)


def test_culling_gives_the_same_image_as_casting_every_pixel(caster: Raycaster) -> None:
    rng = np.random.default_rng(3)
    solids = [pack(BOX, 1, 1, np.array([0, 0, 4.0]), np.array([5.0, 5.0, 0.05]))]
    for i in range(30):
        a = rng.uniform([-1.0, -0.8, 0.6], [1.0, 0.8, 3.0])
        b = a + rng.normal(0, 0.4, 3)
        kind = (SPHERE, CAPSULE, BOX)[i % 3]
        if kind == BOX:
            solids.append(pack(BOX, 10 + i, 2, a, np.abs(rng.normal(0.1, 0.05, 3)) + 0.02))
        else:
            solids.append(pack(kind, 10 + i, 2, a, b, radius=float(rng.uniform(0.02, 0.15))))
    s = np.stack(solids)
    culled = caster.render(s, np.eye(4))
    full = caster.render(s, np.eye(4), cull=False)
    assert np.array_equal(culled.object_id, full.object_id)
    assert np.array_equal(culled.depth_m, full.depth_m)


def _controller(require_override: bool = False) -> RobotController:
    return RobotController(
        q0=np.zeros(6),
        vmax=np.array([4.7, 4.7, 4.7, 7.8, 7.8, 12.5]),
        amax=np.array([18.0, 18.0, 18.0, 30.0, 30.0, 50.0]),
        settings=ControllerSettings(require_override=require_override),
    )


def test_trajectory_is_followed_within_the_limits() -> None:
    c = _controller()
    goals = [np.array([1.0, 0.5, -0.8, 2.0, -1.0, 3.0]), np.array([-0.5, 0.2, 0.4, -1.0, 0.5, 0.0])]
    for g in goals:
        c.command(Move(goal_rad=g, speed_fraction=0.7))
    dt = 0.001
    qs = []
    t = 0
    while not c.idle or len(qs) < 2:
        qs.append(c.step(t).q_cmd)
        t += int(dt * 1e9)
        assert t < 20e9, "the moves never finished"
    qs = np.array(qs)
    v = np.diff(qs, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    assert np.all(np.abs(v) <= 0.7 * c.vmax * (1 + 1e-6))
    # Accelerations within the limits up to the 1 ms discretisation of the scale ramp.
    assert np.all(np.abs(a) <= c.amax * 1.01)
    np.testing.assert_allclose(qs[-1], goals[-1], atol=1e-12)


@pytest.mark.parametrize("fraction", [0.3, 0.6, 1.0])
def test_protective_stop_within_the_braking_distance(fraction: float) -> None:
    c = _controller()
    c.command(Move(goal_rad=np.array([2.5, 0, 0, 0, 0, 0]), speed_fraction=fraction))
    t, dt = 0, 1_000_000
    for _ in range(400):
        st = c.step(t)
        t += dt
    v0, q0 = st.qd_cmd.copy(), st.q_cmd.copy()
    assert abs(v0[0]) > 0.25 * fraction * c.vmax[0]  # it is moving
    c.protective_stop(t)
    while c.step(t).moving:
        t += dt
    travelled = abs(c.q_cmd[0] - q0[0])
    predicted = float(c.braking_distance(v0)[0])
    assert travelled <= predicted + abs(v0[0]) * 2e-3  # within the model (+ one tick each way)
    assert travelled >= 0.8 * predicted  # and it does not stop implausibly early


def test_no_fresh_override_means_no_motion() -> None:
    c = RobotController(q0=np.zeros(6), vmax=np.full(6, 2.0), amax=np.full(6, 8.0))
    c.command(Move(goal_rad=np.ones(6)))
    t = 0
    for _ in range(500):
        c.step(t)
        t += 2_000_000
    assert np.all(c.q_cmd == 0)
    c.set_override(1.0, False, t)
    for _ in range(20):
        c.step(t)
        t += 2_000_000
    assert np.any(c.q_cmd != 0)  # fresh override: it moves
    for _ in range(200):
        c.step(t)
        t += 2_000_000  # the override goes stale: it slows to a halt
    assert c.s == 0.0


@pytest.mark.parametrize("fraction", [0.35, 1.0])
def test_an_override_that_goes_stale_brakes_as_a_protective_stop_does(fraction: float) -> None:
    """The watchdog: the supervisor's S_p counts on the robot braking once its override
    expires, so the controller brakes as for a requested stop, the timeout later,
    rather than ramping its speed scale down (which takes longer than braking)."""

    def run(lose: bool) -> tuple[float, float]:
        c = _controller(require_override=True)
        c.command(Move(goal_rad=np.array([2.5, 0, 0, 0, 0, 0]), speed_fraction=fraction))
        t, dt = 0, 1_000_000
        for _ in range(400):
            c.set_override(1.0, False, t)
            st = c.step(t)
            t += dt
        q0, t0 = st.q_cmd[0], t
        if not lose:
            c.protective_stop(t)
        while c.step(t).moving:
            if not lose:
                c.set_override(0.0, True, t)
            t += dt
        return (t - t0) / 1e9, abs(c.q_cmd[0] - q0)

    stop_s, stop_rad = run(lose=False)
    lost_s, lost_rad = run(lose=True)
    timeout_s = ControllerSettings().override_timeout_s
    # the same braking, the override's timeout later
    assert lost_s == pytest.approx(stop_s + timeout_s, abs=2e-3)
    v = fraction * _controller().vmax[0]
    assert lost_rad <= stop_rad + v * (timeout_s + 2e-3)


def test_an_override_stamped_ahead_of_the_controller_does_not_feed_its_watchdog() -> None:
    """Issue 26, row 2: one driver override stamped an hour ahead kept the arm going."""
    c = RobotController(q0=np.zeros(6), vmax=np.full(6, 2.0), amax=np.full(6, 8.0))
    c.command(Move(goal_rad=np.ones(6)))
    c.set_override(1.0, False, 3600 * 10**9)  # before its first step: judged when applied
    c.set_override(1.0, False, 3600 * 10**9, received_ns=0)  # refused on arrival
    assert c.refused_ahead == 1
    t = 0
    for _ in range(500):
        c.step(t)
        t += 2_000_000
    assert np.all(c.q_cmd == 0)
    c.set_override(1.0, False, t + 5_000_000)  # 5 ms ahead: within the clock skew allowed
    c.step(t)
    c.step(t + 4_000_000)
    assert np.any(c.q_cmd != 0)


@pytest.mark.parametrize(("scale", "stop"), [(0.0, True), (0.3, False)])
def test_a_forged_faster_override_never_lifts_the_supervisors_within_its_window(
    scale: float, stop: bool
) -> None:
    """Issue 26, row 2: the controller applied the override that arrived last, so a
    forged 1.0 at 100 Hz between the supervisor's stops (or its 0.3) moved the arm."""
    c = RobotController(q0=np.zeros(6), vmax=np.full(6, 2.0), amax=np.full(6, 8.0))
    c.command(Move(goal_rad=np.ones(6)))
    t, fastest = 0, 0.0
    for i in range(400):  # 2 s at 200 Hz: the supervisor every 10 ms, a forger between
        if i % 2 == 0:
            c.set_override(scale, stop, t, received_ns=t)
        else:  # stamped newer than the supervisor's, up to the clock skew allowed
            c.set_override(1.0, False, t + 9_000_000, received_ns=t)
        c.step(t)
        fastest = max(fastest, c.s)
        t += 5_000_000
    assert fastest <= scale + 1e-12
    if stop:
        assert np.all(c.q_cmd == 0) and c.stop_requested


def _small_sim(seed: int, people: bool = True) -> CellSim:
    cam = CameraSpec(
        name="cam",
        look_from_m=(-0.8, 1.0, 1.8),
        look_at_m=(1.0, 0.0, 0.5),
        effects="realistic",
        render_rgb=True,
    )
    settings = SimSettings(
        seed=seed,
        controller=ControllerSettings(require_override=False),
        cameras=(cam,),
        people=(PersonSpec(start_xy_m=(2.5, 0.0), end_xy_m=(0.8, 0.0), pause_s=0.5),)
        if people
        else (),
    )
    return CellSim(settings, CONFIGS_DIR)


def test_a_seed_repeats_a_run_bit_for_bit() -> None:
    codec = Codec()
    runs = []
    for seed in (7, 7, 8):
        outs = run(_small_sim(seed), 1.0)
        assert outs is not None
        runs.append([(o.stream, codec.encode(o.msg)) for o in outs])
    assert runs[0] == runs[1]
    depth = [[p for s, p in r if s.endswith("/depth")] for r in runs]
    assert depth[0] != depth[2]  # another seed, other noise


def test_ground_truth_twins_are_consistent() -> None:
    sim = _small_sim(1)
    outs = list(run(sim, 2.0) or [])
    streams = {o.stream for o in outs}
    for s in (
        "robot/joint_state",
        "sim/truth/joint_state",
        "sim/truth/markers",
        "sim/truth/skeletons",
        "camera/cam/depth",
        "camera/cam/rgb",
        "camera/cam/camera_info",
    ):
        assert s in streams
    truth_js = [o.msg for o in outs if o.stream == "sim/truth/joint_state"]
    markers = [o.msg for o in outs if o.stream == "sim/truth/markers"]
    by_stamp = {m.stamp_ns: m for m in truth_js}
    checked = 0
    for m in markers:
        js = by_stamp.get(m.stamp_ns)
        if js is None:
            continue
        tool = sim.arm.fk(np.array(js.position_rad))
        np.testing.assert_allclose(np.array(m.positions_m), sim.marker_positions(tool), atol=1e-9)
        checked += 1
    assert checked > 10
    skel = [o.msg for o in outs if o.stream == "sim/truth/skeletons"][-1]
    assert skel.people and skel.people[0].joint("head") is not None
    # The robot moved along its cycle.
    q = np.array([o.msg.position_rad for o in outs if o.stream == "robot/joint_state"])
    assert np.ptp(q, axis=0).max() > 0.05


def test_sim_settings_errors_name_the_field(write_config) -> None:  # type: ignore[no-untyped-def]
    from bus import ConfigError
    from services.cellconfig import load_cell_config

    cfg = write_config("""
        [cell]
        id = "s"
        [[hosts]]
        name = "a"
        services = ["sim"]
        [services.sim]
        joint_state_rate_hz = 5000
    """)
    with pytest.raises(
        ConfigError, match=r"services.sim.joint_state_rate_hz: Expected `float` <= 1000"
    ):
        load_cell_config(cfg)
    _ = msgspec


def test_sim_service_runs_on_the_bus_and_records(tmp_path: Path, write_config, port: int) -> None:  # type: ignore[no-untyped-def]
    """``hricell run sim`` through the launcher, recorded by ``hricell record``."""
    import signal
    import subprocess
    import time

    from bus.mcap_reader import RecordingReader
    from services.launcher import wait_for_endpoint

    from ..cells import cell_toml
    from ..conftest import hricell

    endpoint = f"tcp/127.0.0.1:{port}"
    robot = CONFIGS_DIR / "robots" / "lrmate200ib_opw.toml"
    sim = f"""
        robot = "{robot}"
        [services.sim.controller]
        require_override = false
        [[services.sim.people]]
        start_xy_m = [3.0, 0.0]
        end_xy_m = [0.8, 0.0]
        [[services.sim.cameras]]
        name = "cam"
        effects = "realistic"
        render_rgb = false
    """
    cfg = write_config(cell_toml("simt", endpoint, {"sim": sim}))
    launcher = hricell("launch", "--config", str(cfg), "--host", "a", stderr=subprocess.DEVNULL)
    out = tmp_path / "sim.mcap"
    try:
        assert wait_for_endpoint(endpoint, 30)
        rec = hricell(
            "record",
            "--out",
            str(out),
            "--config",
            str(cfg),
            "--duration",
            "6",
            stderr=subprocess.DEVNULL,
        )
        assert rec.wait(timeout=60) == 0
    finally:
        launcher.send_signal(signal.SIGINT)
        launcher.wait(timeout=30)
    summary = RecordingReader(out).summarize()
    assert summary.damage is None
    per = summary.per_key
    for stream in (
        "camera/cam/depth",
        "camera/cam/camera_info",
        "robot/joint_state",
        "sim/truth/joint_state",
        "sim/truth/markers",
        "sim/truth/skeletons",
    ):
        assert per.get(f"hricell/simt/{stream}", 0) > 0, f"{stream} missing from {sorted(per)}"
    assert summary.schemas["hricell/simt/camera/cam/depth"] == "foxglove.RawImage"
    _ = time


def _effects_controller(**effects: float) -> RobotController:
    from sim.controller import RobotEffects

    return RobotController(
        q0=np.zeros(6),
        vmax=np.full(6, 2.0),
        amax=np.full(6, 8.0),
        settings=ControllerSettings(require_override=False),
        effects=RobotEffects(**effects),
        gravity_torque=lambda q: np.array([0, 20 * np.cos(q[1]), 5.0, 0, 0, 0]),
    )


def _drive(c: RobotController, goal: np.ndarray, t: int) -> int:
    c.command(Move(goal_rad=goal))
    while not c.idle:
        c.step(t)
        t += 2_000_000
    for _ in range(200):  # settle
        c.step(t)
        t += 2_000_000
    return t


def test_servo_lag_trails_the_command_by_the_time_constant() -> None:
    c = _effects_controller(servo_lag_s=0.05)
    c.command(Move(goal_rad=np.array([2.0, 0, 0, 0, 0, 0]), speed_fraction=0.5))
    t = 0
    for _ in range(500):  # into the cruise phase (1 rad/s)
        st = c.step(t)
        t += 1_000_000
    lag = st.q_cmd[0] - st.q_motor[0]
    assert lag == pytest.approx(st.qd_cmd[0] * 0.05, rel=0.05)  # first order: v * tau
    assert np.allclose(st.q_measured, st.q_motor)  # the encoders see the motor


def test_backlash_is_a_dead_band_on_reversal() -> None:
    c = _effects_controller(backlash_rad=0.01)
    t = _drive(c, np.array([0.5, 0, 0, 0, 0, 0]), 0)
    assert c.link_angles()[0] == pytest.approx(0.5 - 0.005)  # trailing by half the band
    t = _drive(c, np.array([0.2, 0, 0, 0, 0, 0]), t)
    assert c.link_angles()[0] == pytest.approx(0.2 + 0.005)  # now trailing the other way
    t = _drive(c, np.array([0.206, 0, 0, 0, 0, 0]), t)
    assert c.link_angles()[0] == pytest.approx(0.205)  # inside the band: the link did not move


def test_gravity_sag_and_encoder_quantisation() -> None:
    c = _effects_controller(gravity_compliance_rad_per_nm=1e-4, encoder_resolution_rad=1e-3)
    _drive(c, np.array([0.0, 0.3004, 0, 0, 0, 0]), 0)
    link = c.link_angles()
    assert link[1] == pytest.approx(0.3004 - 1e-4 * 20 * np.cos(0.3004), abs=1e-6)
    assert link[2] == pytest.approx(-1e-4 * 5.0)
    assert c.measured()[1] == pytest.approx(0.300)  # quantised to 1 mrad, sag unseen


def test_camera_timing_latency_offset_drift_and_drops() -> None:
    from sim.scene import CameraTiming

    timing = CameraTiming(latency_s=0.04, clock_offset_s=0.5, clock_drift_ppm=100.0, drop_prob=0.3)
    cam = CameraSpec(name="cam", effects="ideal", render_rgb=False, timing=timing)
    sim = CellSim(
        SimSettings(controller=ControllerSettings(require_override=False), cameras=(cam,)),
        CONFIGS_DIR,
    )
    outs = list(run(sim, 3.0) or [])
    depth = [o for o in outs if o.stream == "camera/cam/depth"]
    exposures = 3.0 * 30
    assert 0.55 * exposures < len(depth) < 0.85 * exposures  # ~30 % dropped
    for o in depth:
        exposure = o.publish_ns - int(0.04e9)
        k = round((exposure - sim.start_ns) * 30 / 1e9)
        assert abs(exposure - sim.start_ns - int(k * 1e9 / 30)) <= 1  # exposed on the frame grid
        expected = exposure + int(0.5e9) + (exposure - sim.start_ns) * 100e-6
        assert abs(o.msg.stamp_ns - expected) <= 2


def test_lens_distortion_moves_pixels_where_the_model_says() -> None:
    from sensors.pinhole import project

    k = Intrinsics(
        width=640,
        height=480,
        fx=580.0,
        fy=580.0,
        cx=319.5,
        cy=239.5,
        dist=(-0.25, 0.08, 0.001, -0.0005, 0.0),
    )
    rc = Raycaster(pixel_rays(k), k.fx, k.fy, k.cx, k.cy, margin_px=12.0)
    centre = np.array([0.55, 0.35, 1.6])  # well off-axis, where distortion is large
    buf = rc.render(np.stack([pack(SPHERE, 5, 5, centre, radius=0.05)]), np.eye(4))
    v, u = np.nonzero(buf.object_id == 5)
    u_pred, v_pred = project(k, centre)
    u_ideal = 580 * centre[0] / centre[2] + 319.5
    assert abs(u.mean() - u_pred) < 1.0 and abs(v.mean() - v_pred) < 1.0
    assert abs(u_pred - u_ideal) > 5  # the lens really moved it


def test_disparity_models_agree_and_quantise() -> None:
    from sensors.disparity import (
        NO_DATA,
        depth_from_disparity_linear,
        depth_from_disparity_tan,
        disparity_from_depth_linear,
        quantize_depth,
    )

    z = np.linspace(0.5, 4.0, 200)
    d = disparity_from_depth_linear(z)
    np.testing.assert_allclose(depth_from_disparity_linear(d), z, rtol=1e-12)
    # [HRI-3D] eq. 8 and the inverse-linear form are fits to different devices: they
    # differ by up to ~5 % over 0.5-4 m (2-9 cm), which is why each cell calibrates its own.
    np.testing.assert_allclose(depth_from_disparity_tan(d), z, rtol=0.06)
    assert np.isnan(depth_from_disparity_linear(np.array([NO_DATA]))).all()
    q = quantize_depth(np.array([2.0, 2.004, 2.008]))
    step = 2.0**2 * 0.0030711016
    assert np.abs(q - np.array([2.0, 2.004, 2.008])).max() <= step / 2 + 1e-9


def test_dark_surfaces_lose_their_depth(caster: Raycaster) -> None:
    dark = pack(BOX, 1, 9, np.array([-0.5, 0, 2.05]), np.array([0.4, 0.4, 0.05]))
    light = pack(BOX, 2, 1, np.array([0.5, 0, 2.05]), np.array([0.4, 0.4, 0.05]))
    buf = caster.render(np.stack([dark, light]), np.eye(4))
    effects = DepthEffects(dark_dropout=True, dark_materials=(9,), dark_dropout_prob=0.9)
    z = apply_depth_effects(buf, effects, np.random.default_rng(2))
    lost_dark = float((z[buf.object_id == 1] == 0).mean())
    assert lost_dark == pytest.approx(0.9, abs=0.02)
    assert np.all(z[buf.object_id == 2] > 0)


def test_frames_turn_back_into_arrays_with_row_padding_and_encoding_checked() -> None:
    from bus.messages import FoxgloveTime, RawImage
    from sensors.camera_frames import depth_m, frame_messages, rgb_pixels
    from sensors.kinect import KINECT_V1_DEPTH, KINECT_V1_RGB

    mm = (np.arange(480 * 640) % 4000).astype(np.uint16).reshape(480, 640)
    rgb = (np.arange(480 * 640 * 3) % 251).astype(np.uint8).reshape(480, 640, 3)
    msgs = dict(frame_messages("c", 5, mm, KINECT_V1_DEPTH, rgb, KINECT_V1_RGB))
    np.testing.assert_array_equal(depth_m(msgs["camera/c/depth"]), mm / 1000.0)  # type: ignore[arg-type]
    np.testing.assert_array_equal(rgb_pixels(msgs["camera/c/rgb"]), rgb)  # type: ignore[arg-type]
    padded = np.zeros((2, 8), np.uint8)  # 3 pixels of 16 bits per row, 2 bytes of padding
    padded[:, :6] = np.array([[1, 0, 2, 0, 3, 0], [4, 0, 5, 0, 6, 0]])
    msg = RawImage(
        stamp_ns=1, timestamp=FoxgloveTime.from_ns(1), width=3, height=2,
        encoding="16UC1", step=8, data=padded.tobytes(),
    )  # fmt: skip
    np.testing.assert_array_equal(depth_m(msg), np.array([[1, 2, 3], [4, 5, 6]]) / 1000.0)
    with pytest.raises(ValueError, match="expected 'rgb8'"):
        rgb_pixels(msg)


def test_frames_drawn_on_the_render_thread_are_those_drawn_in_line() -> None:
    """The node's render thread changes when frames are drawn, not what they show."""
    settings = SimSettings(
        seed=3,
        cameras=(
            CameraSpec(name="a", fps=10.0, effects="realistic", rgb_every=2),
            CameraSpec(name="b", fps=5.0, phase_s=0.05, render_rgb=False),
        ),
        people=(PersonSpec(start_xy_m=(2.5, 0.3), end_xy_m=(1.0, 0.3), speed_m_s=1.0),),
    )

    def frames(render_thread: bool) -> dict[tuple[str, int], bytes]:
        sim = CellSim(settings, CONFIGS_DIR, render_thread=render_thread)
        out: dict[tuple[str, int], bytes] = {}
        try:
            t = sim.start_ns
            while t < sim.start_ns + int(1.5e9):
                t += 10_000_000
                # In line the outputs are due at once; from the thread, once drawn.
                deadline = time.monotonic() + 10.0
                while True:
                    got = sim.advance(t)
                    for o in got:
                        if isinstance(o.msg, RawImage):
                            out[(o.stream, o.msg.stamp_ns)] = bytes(o.msg.data)
                    if not render_thread or not sim._in_flight or time.monotonic() > deadline:
                        break
                    time.sleep(0.002)
        finally:
            sim.close()
        # Frames made well before the end (one in flight then is only later).
        return {k: v for k, v in out.items() if k[1] <= sim.start_ns + int(1.2e9)}

    inline, threaded = frames(False), frames(True)
    assert len(inline) > 20 and {s for s, _ in inline} >= {"camera/a/depth", "camera/b/depth"}
    assert inline.keys() == threaded.keys()
    assert all(inline[k] == threaded[k] for k in inline)
