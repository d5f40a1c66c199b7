"""``hricell diagnose RECORDING.mcap --config CELL.toml``: real MCAP recordings of the
simulated cell with concealed effects (camera and robot) are re-simulated from the
config alone; the hidden effect is named and fitted, a null recording gives no
finding, the written effects reproduce the recording, a bad message is reported
and skipped, and ``--expected OTHER.mcap`` takes another recording as the
expected one."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import numpy as np
import pytest

from bus.base_bus import RawSample
from bus.mcap_writer import McapRecorder
from configs import CONFIGS_DIR
from diagnosis.camera_diagnose import depth_rms
from diagnosis.effects_file import apply_effects
from diagnosis.mcap_cases import CameraCase, base_settings, record_case, settings_toml
from diagnosis.mcap_mode import diagnose_recording
from diagnosis.mcap_report import mcap_summary
from diagnosis.recording import read_recording
from diagnosis.resim import find_origin
from sim.engine import CellSim
from sim.run import run
from sim.scene import SimSettings
from tools.cli import main
from tools.diagnose.command import load_sim_settings

DURATION = 8.0


def _case(
    tmp: Path, name: str, truth: dict[str, dict[str, float]], seed: int = 3
) -> tuple[Path, Path]:
    rec = tmp / f"{name}.mcap"
    settings = record_case(CameraCase(name, seed, truth, duration_s=DURATION), rec)
    cfg = tmp / f"{name}.toml"
    cfg.write_text(settings_toml(settings))
    return rec, cfg


@pytest.fixture(scope="module")
def scale_bias(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return _case(tmp_path_factory.mktemp("scale"), "scale", {"depth_scale_bias": {"scale": 1.015}})


def test_hidden_depth_scale_bias_is_named_and_fitted(
    scale_bias: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec, cfg = scale_bias
    code = main(["diagnose", str(rec), "--config", str(cfg), "--out", str(tmp_path / "out")])
    out = capsys.readouterr().out
    assert code == 1
    report = json.loads((tmp_path / "out" / "diagnosis.json").read_text())
    assert report["verdict"] == "mismatch"
    assert [f["effect"] for f in report["findings"]] == ["depth_scale_bias"], report["findings"]
    f = report["findings"][0]
    assert f["channels"] == ["camera/kinect_a/depth"]
    assert f["parameters"]["scale"] - 1 == pytest.approx(0.015, rel=0.05)
    lo, hi = f["parameter_ci"]["scale"]
    assert lo <= f["parameters"]["scale"] <= hi
    assert f["heldout_rms_after"] <= 1.2 * f["noise_floor_rms"] < f["heldout_rms_before"]
    assert f["where"]["region"]["depth_m"], "the depth bins where it shows"
    assert "depth reads 1.5" in out and "long on kinect_a" in out
    html = (tmp_path / "out" / "diagnosis.html").read_text()
    assert "depth_scale_bias: residual vs depth (m)" in html
    # the joint channels were diagnosed too and are clean
    assert "robot/joint_state" in report["streams"]


def test_null_recording_is_a_match(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rec, cfg = _case(tmp_path, "null", {}, seed=4)
    code = main(["diagnose", str(rec), "--config", str(cfg), "--out", str(tmp_path / "out")])
    assert code == 0, capsys.readouterr().out
    report = json.loads((tmp_path / "out" / "diagnosis.json").read_text())
    assert report["findings"] == [] and report["ambiguous"] == []
    assert report["streams"]["sim/truth/markers"]["rms_m"] == pytest.approx(0.0, abs=1e-9)


def test_realistic_camera_as_configured_is_a_match(tmp_path: Path) -> None:
    """A Kinect whose config says "realistic" (noise, disparity rounding, range limits,
    grazing and dark dropout, flying pixels): nothing it models is reported."""
    base = base_settings(11)
    cam = msgspec.structs.replace(base.cameras[0], effects="realistic")
    settings = msgspec.structs.replace(base, cameras=(cam,))
    rec = tmp_path / "realistic.mcap"
    record_case(CameraCase("realistic", 11, {}, duration_s=DURATION), rec, settings)
    d = diagnose_recording(rec, settings, CONFIGS_DIR, max_frames=12)
    assert d.report["findings"] == [] and d.report["ambiguous"] == [], d.report["findings"]
    overall = d.cameras["kinect_a"].locate["overall"]
    assert overall["missing_fraction"] == pytest.approx(
        overall["expected_missing_fraction"], abs=0.01
    )


def test_written_camera_effects_reproduce_the_recording(tmp_path: Path) -> None:
    truth = {"depth_offset": {"offset_m": 0.02}, "lens_distortion": {"k1": 0.08, "k2": 0.0}}
    rec, cfg = _case(tmp_path, "pair", truth, seed=5)
    fx = tmp_path / "effects.toml"
    out = tmp_path / "a"
    code = main(
        ["diagnose", str(rec), "--config", str(cfg), "--out", str(out), "--write-effects", str(fx)]
    )
    assert code == 1
    before = json.loads((out / "diagnosis.json").read_text())
    assert {f["effect"] for f in before["findings"]} == set(truth)
    ideal_rms = max(f["heldout_rms_before"] for f in before["findings"])
    assert "[cameras.kinect_a]" in fx.read_text()
    settings, config_dir = load_sim_settings(cfg)
    fitted = apply_effects(settings, fx)
    assert isinstance(fitted, SimSettings)
    cam = fitted.cameras[0]
    assert cam.depth_effects().offset_m == pytest.approx(0.02, rel=0.05)
    assert cam.depth.dist[0] == pytest.approx(0.08, rel=0.1)
    # re-simulating with the written effects: nothing left to find, residual at the noise
    after = diagnose_recording(rec, fitted, config_dir)
    assert after.report["findings"] == [] and after.report["ambiguous"] == []
    d = after.cameras["kinect_a"]
    rms, noise = depth_rms(d.data, d.final.x, d.data.held)
    assert rms <= 1.2 * noise < ideal_rms


def test_hidden_servo_lag_is_found_on_the_joint_stream(tmp_path: Path) -> None:
    rec, cfg = _case(tmp_path, "lag", {"servo_lag": {"servo_lag_s": 0.02}}, seed=6)
    settings, config_dir = load_sim_settings(cfg)
    d = diagnose_recording(rec, settings, config_dir, max_frames=4)
    found = {(f["stream"], f["effect"]) for f in d.report["findings"]}
    # the encoders and the simulator's link angles both lag; nothing else is found
    assert found == {("robot/joint_state", "servo_lag"), ("sim/truth/joint_state", "servo_lag")}
    f = next(f for f in d.report["findings"] if f["stream"] == "robot/joint_state")
    assert f["parameters"]["servo_lag_s"] == pytest.approx(0.02, rel=0.05)
    assert f["channels"][0].startswith("robot/joint_state:q")
    assert not any(f["channels"][0].startswith("camera/") for f in d.report["findings"])
    # the markers follow the lagged arm: located as not noise
    assert not d.report["streams"]["sim/truth/markers"]["consistent"]


def test_robot_that_stops_later_and_longer_gives_braking_delay(tmp_path: Path) -> None:
    truth = {"braking_delay": {"braking_delay_s": 0.04, "brake_decel_ratio": 0.8}}
    rec = tmp_path / "brake.mcap"
    case = CameraCase("brake", 10, truth, duration_s=DURATION, stops_s=((3.0, 4.5),))
    settings = record_case(case, rec)
    cfg = tmp_path / "brake.toml"
    cfg.write_text(settings_toml(settings))
    fx = tmp_path / "fx.toml"
    out = tmp_path / "out"
    args = ["diagnose", str(rec), "--config", str(cfg), "--out", str(out), "--max-frames", "4"]
    assert main([*args, "--write-effects", str(fx)]) == 1
    report = json.loads((out / "diagnosis.json").read_text())
    assert [f["effect"] for f in report["findings"]] == ["braking_delay"], report["findings"]
    f = report["findings"][0]
    # the reaction acts at the controller's 8 ms steps: the delay is known to one step
    assert abs(f["parameters"]["braking_delay_s"] - 0.04) <= 0.004
    assert f["parameters"]["brake_decel_ratio"] == pytest.approx(0.8, rel=0.02)
    assert f["heldout_rms_after"] < 0.01 * f["heldout_rms_before"]
    assert "braking_delay: residual in the protective stops" in (out / "diagnosis.html").read_text()
    loaded, _ = load_sim_settings(cfg)
    fitted = apply_effects(loaded, fx)
    assert isinstance(fitted, SimSettings)
    assert fitted.controller.reaction_s == pytest.approx(0.05 + 0.04, abs=0.004)
    # the same stop with the configured braking: nothing found
    null = tmp_path / "null.mcap"
    record_case(CameraCase("null", 10, {}, duration_s=DURATION, stops_s=((3.0, 4.5),)), null)
    d = diagnose_recording(null, loaded, CONFIGS_DIR, max_frames=4)
    assert d.report["findings"] == [] and d.report["ambiguous"] == []


def test_expected_recording_instead_of_a_resimulation(tmp_path: Path) -> None:
    meas, cfg = _case(tmp_path, "lagged", {"servo_lag": {"servo_lag_s": 0.015}}, seed=7)
    ideal, _ = _case(tmp_path, "ideal", {}, seed=7)
    settings, config_dir = load_sim_settings(cfg)
    d = diagnose_recording(meas, settings, config_dir, expected=ideal, max_frames=4)
    assert d.report["origin"]["method"].startswith("robot/status")
    lag = [f for f in d.report["findings"] if f["effect"] == "servo_lag"]
    assert lag and lag[0]["parameters"]["servo_lag_s"] == pytest.approx(0.015, rel=0.05)


def test_a_bad_message_is_reported_and_skipped(
    scale_bias: tuple[Path, Path], tmp_path: Path
) -> None:
    src, _ = scale_bias
    bad = tmp_path / "bad.mcap"
    w = McapRecorder(bad)
    from bus.mcap_reader import RecordingReader

    n = 0
    for m in RecordingReader(src).messages():
        payload = m.data
        if m.key.endswith("robot/joint_state"):
            n += 1
            if n == 5:
                payload = b'{"stamp_ns": -1, "names": []}'
        w.write(RawSample(m.key, payload, m.encoding, m.log_time_ns))
    w.close()
    rec = read_recording(bad)
    assert rec.bad_messages == {"hricell/diag/robot/joint_state": 1}
    assert any(":hricell/diag/robot/joint_state:#5:" in x for x in rec.warnings), rec.warnings
    assert rec.joints is not None and len(rec.joints) == n - 1


def test_not_an_mcap_file_exits_2(
    tmp_path: Path, scale_bias: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not mcap")
    code = main(
        ["diagnose", str(junk), "--config", str(scale_bias[1]), "--out", str(tmp_path / "o")]
    )
    assert code == 2
    assert "not an MCAP file" in capsys.readouterr().err


def test_origin_found_when_the_recording_missed_the_start(tmp_path: Path) -> None:
    """A recorder that started 1.2 s after the simulator: the task transitions of
    robot/status give the start back, on the joint-state period."""
    settings = base_settings(8)
    start = 1_700_000_000_000_000_000
    rec_path = tmp_path / "late.mcap"
    record_case(CameraCase("late", 8, {}, duration_s=DURATION), rec_path, settings, start_ns=start)
    late = tmp_path / "late_cut.mcap"
    w = McapRecorder(late)
    from bus.mcap_reader import RecordingReader

    for m in RecordingReader(rec_path).messages():
        if m.log_time_ns >= start + 1_200_000_000:
            w.write(RawSample(m.key, m.data, m.encoding, m.log_time_ns))
    w.close()
    from diagnosis.mcap_cases import ROBOTS_DIR

    origin = find_origin(settings, ROBOTS_DIR, read_recording(late, 2))
    assert origin.start_ns == start
    assert origin.agreement == pytest.approx(1.0)


def test_simulator_renders_from_the_extrinsic_offset_and_steps_alike_without_frames() -> None:
    from diagnosis.mcap_cases import ROBOTS_DIR
    from kinematics.robot_config import Placement

    settings = base_settings(9)
    cam = settings.cameras[0]
    off = msgspec.structs.replace(cam, extrinsic_offset=Placement(xyz_m=(0.0, 0.0, 0.1)))
    assert np.allclose(
        off.rendered_base_T_depth()[:3, 3],
        cam.base_T_depth()[:3, 3] + 0.1 * cam.base_T_depth()[:3, 2],
    )
    a = CellSim(settings, ROBOTS_DIR)
    b = CellSim(settings, ROBOTS_DIR, render_frames=False)
    qa = [o.msg.position_rad for o in run(a, 2.0) if o.stream == "robot/joint_state"]  # type: ignore[union-attr,attr-defined]
    outs_b = list(run(b, 2.0))  # type: ignore[arg-type]
    qb = [o.msg.position_rad for o in outs_b if o.stream == "robot/joint_state"]
    assert qa == qb
    assert not any(o.stream.startswith("camera/") for o in outs_b)


def test_apply_effects_merges_onto_the_configured_cell(tmp_path: Path) -> None:
    settings = base_settings(12)
    snippet = tmp_path / "fx.toml"
    snippet.write_text(
        "[robot_effects]\nservo_lag_s = 0.01\n\n[controller]\nreaction_s = 0.09\n\n"
        "[cameras.kinect_a]\nscale = 1.01\ndist = [0.05, -0.01, 0, 0, 0]\n"
        "extrinsic_offset = {xyz_m = [0.0, 0.0, 0.02], rpy_rad = [0.0, 0.01, 0.0]}\n"
    )
    out = apply_effects(settings, snippet)
    assert isinstance(out, SimSettings)
    cam = out.cameras[0]
    assert cam.depth_effects().scale == 1.01
    assert cam.depth_effects().noise  # the configured noise is kept
    assert cam.depth.dist == (0.05, -0.01, 0.0, 0.0, 0.0)
    assert cam.extrinsic_offset is not None and cam.extrinsic_offset.xyz_m == (0.0, 0.0, 0.02)
    moved = cam.rendered_base_T_depth()[:3, 3] - cam.base_T_depth()[:3, 3]
    assert np.allclose(moved, 0.02 * cam.base_T_depth()[:3, 2])
    assert out.controller.reaction_s == 0.09
    assert out.controller.require_override is False  # unchanged fields stay
    assert out.robot_effects.servo_lag_s == 0.01


def test_a_camera_no_candidate_explains_is_listed_unexplained(
    scale_bias: tuple[Path, Path],
) -> None:
    """The 1.5 % depth scale bias with no camera candidate allowed: the camera's depth
    is listed as unexplained (and, with every candidate, it is not)."""
    rec, cfg = scale_bias
    settings, config_dir = load_sim_settings(cfg)
    d = diagnose_recording(rec, settings, config_dir, max_frames=4, camera_candidates=[])
    (u,) = [u for u in d.report["unexplained"] if u["stream"] == "camera/kinect_a/depth"]  # type: ignore[attr-defined]
    assert u["channel"] == "depth_m" and u["unit"] == "m"
    assert u["heldout_rms"] > 1.2 * u["noise_floor_rms"]
    assert "no candidate explains it" in u["evidence"]
    assert d.report["verdict"] == "mismatch, unexplained"
    lines = mcap_summary(d)
    assert any(
        x.startswith("unexplained: camera/kinect_a/depth:depth_m:") and " mm" in x for x in lines
    )
    full = diagnose_recording(rec, settings, config_dir, max_frames=4)
    stream = full.report["streams"]["camera/kinect_a/depth"]  # type: ignore[index]
    assert stream["heldout_rms"] <= 1.2 * stream["noise_floor_rms"]
    assert not [u for u in full.report["unexplained"] if u["stream"].startswith("camera/")]  # type: ignore[attr-defined]
