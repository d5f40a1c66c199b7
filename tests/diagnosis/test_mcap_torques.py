"""Joint torques in the MCAP mode: ``robot/joint_state.effort_nm`` of a real MCAP
recording of a simulated Panda ([GAZ-PANDA]'s inertias) with hidden friction and a
sensor offset, diagnosed against another recording (positions only) and the arm's
inverse dynamics (``--robot``); a recording whose efforts stop half-way is reported,
not diagnosed."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np
import pytest

from bus.base_bus import RawSample
from bus.mcap_writer import McapRecorder
from bus.messages import JointState
from configs import CONFIGS_DIR
from diagnosis.mcap_mode import diagnose_recording
from diagnosis.mcap_report import mcap_summary
from diagnosis.torque import motion
from kinematics import ArmModel, load_robot_config

ROBOT = CONFIGS_DIR / "robots" / "franka_panda.toml"
RATE_HZ = 500.0
T0_NS = 1_700_000_000_000_000_000
KEY = "hricell/panda/robot/joint_state"


def _write(path: Path, t_s: np.ndarray, q: np.ndarray, tau: np.ndarray | None) -> None:
    w = McapRecorder(path)
    names = tuple(f"panda_joint{j + 1}" for j in range(q.shape[1]))
    for k in range(len(t_s)):
        stamp = T0_NS + round(t_s[k] * 1e9)
        effort = () if tau is None or np.isnan(tau[k, 0]) else tuple(tau[k].tolist())
        msg = JointState(
            stamp_ns=stamp, names=names, position_rad=tuple(q[k].tolist()), effort_nm=effort
        )
        w.write(RawSample(KEY, msgspec.json.encode(msg), "application/json", stamp))
    w.close()


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, ArmModel]:
    arm = ArmModel.from_config(load_robot_config(ROBOT))
    t = np.arange(0.0, 16.0, 1.0 / RATE_HZ)
    mid = 0.5 * (arm.lower() + arm.upper())
    q = mid + 0.4 * np.column_stack([np.sin(0.6 * (k + 1) * t + k) for k in range(arm.dof)])
    rng = np.random.default_rng(11)
    q_meas = q + rng.normal(0.0, 1e-6, q.shape)
    tg, qg, qd, qdd = motion(t, q_meas)
    model = np.array([arm.inverse_dynamics(qg[k], qd[k], qdd[k]) for k in range(len(tg))])
    extra = np.zeros_like(model)
    extra[:, 1] = 0.4 * np.tanh(qd[:, 1] / 0.01)  # Coulomb friction on joint 2
    extra[:, 4] = 0.3  # a torque sensor's zero on joint 5
    tau = model + extra + rng.normal(0.0, 0.02, model.shape)
    q_at = np.column_stack([np.interp(tg, t, q_meas[:, j]) for j in range(arm.dof)])
    d = tmp_path_factory.mktemp("torques")
    _write(d / "measured.mcap", tg, q_at, tau)
    _write(d / "expected.mcap", t, q, None)
    return d / "measured.mcap", d / "expected.mcap", arm


def test_friction_and_a_sensor_offset_are_found_in_a_recordings_efforts(
    recordings: tuple[Path, Path, ArmModel],
) -> None:
    measured, expected, _ = recordings
    d = diagnose_recording(measured, None, None, expected=expected, robot=ROBOT)
    torques = d.report["streams"]["robot/joint_state"]["torques"]  # type: ignore[index]
    assert torques["model"].startswith("inverse dynamics of")
    found = {c["channel"]: c["terms"] for c in torques["channels"] if c["terms"]}
    assert set(found) == {"tau2_nm", "tau5_nm"}, found
    assert set(found["tau2_nm"]) == {"coulomb_friction"}
    assert found["tau2_nm"]["coulomb_friction"]["value"] == pytest.approx(0.4, rel=0.15)
    assert set(found["tau5_nm"]) == {"torque_offset"}
    assert found["tau5_nm"]["torque_offset"]["value"] == pytest.approx(0.3, rel=0.15)
    for c in torques["channels"]:
        assert c["heldout_rms_after"] <= 1.2 * c["noise_floor_rms"], c
    torque_findings = [f for f in d.report["findings"] if f["effect"] == "torque"]  # type: ignore[attr-defined]
    assert {f["channel"] for f in torque_findings} == {"tau2_nm", "tau5_nm"}
    assert d.report["verdict"] == "mismatch"
    lines = mcap_summary(d)
    assert any(x.startswith("robot/joint_state: torque tau2_nm: coulomb_friction") for x in lines)


def test_efforts_missing_in_part_of_a_recording_are_reported_not_diagnosed(
    recordings: tuple[Path, Path, ArmModel], tmp_path: Path
) -> None:
    _, expected, arm = recordings
    t = np.arange(0.0, 4.0, 1.0 / RATE_HZ)
    q = np.tile(0.5 * (arm.lower() + arm.upper()), (len(t), 1))
    tau = np.zeros_like(q)
    tau[len(t) // 2 :] = np.nan  # efforts stop half-way
    partial = tmp_path / "partial.mcap"
    _write(partial, t, q, tau)
    d = diagnose_recording(partial, None, None, expected=expected, robot=ROBOT)
    assert "torques" not in d.report["streams"].get("robot/joint_state", {})  # type: ignore[attr-defined]
    assert any(
        f"partial.mcap:robot/joint_state.effort_nm: {len(t) - len(t) // 2} of {len(t)} joint "
        "states carry no torque" in w
        for w in d.warnings
    ), d.warnings


def test_the_simulators_hidden_friction_is_found_and_its_effects_file_reproduces_it(
    tmp_path: Path,
) -> None:
    """The simulated LR Mate (estimated link inertias) publishes its torques; Coulomb
    friction on joint 2 and a zero error on joint 3 are found against the
    re-simulation, and the written effects re-simulate the recording's torques."""
    from diagnosis.effects_file import apply_effects, write_mcap_effects
    from diagnosis.mcap_cases import ROBOTS_DIR, CameraCase, base_settings, record_case
    from sim.robot_effects import RobotEffects

    settings = base_settings(5, cameras=0)
    hidden = msgspec.structs.replace(
        settings,
        robot_effects=RobotEffects(
            coulomb_friction_nm=(0.0, 0.8, 0.0, 0.0, 0.0, 0.0),
            torque_offset_nm=(0.0, 0.0, -0.5, 0.0, 0.0, 0.0),
        ),
    )
    rec = tmp_path / "friction.mcap"
    record_case(CameraCase("friction", 5, {}, duration_s=8.0), rec, hidden)
    d = diagnose_recording(rec, settings, ROBOTS_DIR)
    torques = d.report["streams"]["robot/joint_state"]["torques"]  # type: ignore[index]
    assert torques["model"] == "the expected stream's torques"
    found = {c["channel"]: c["terms"] for c in torques["channels"] if c["terms"]}
    assert set(found) == {"tau2_nm", "tau3_nm"}, found
    assert set(found["tau2_nm"]) == {"coulomb_friction"}
    assert found["tau2_nm"]["coulomb_friction"]["value"] == pytest.approx(0.8, rel=0.15)
    assert set(found["tau3_nm"]) == {"torque_offset"}
    assert found["tau3_nm"]["torque_offset"]["value"] == pytest.approx(-0.5, rel=0.15)
    effects = tmp_path / "effects.toml"
    write_mcap_effects(d, effects, source=str(rec))
    after = diagnose_recording(rec, apply_effects(settings, effects), ROBOTS_DIR)  # type: ignore[arg-type]
    again = after.report["streams"]["robot/joint_state"]["torques"]  # type: ignore[index]
    assert not [c for c in again["channels"] if c["terms"]], again
    for c in again["channels"]:
        assert c["heldout_rms_after"] <= 1.2 * c["noise_floor_rms"], c
    assert after.report["verdict"] == "match", after.report
