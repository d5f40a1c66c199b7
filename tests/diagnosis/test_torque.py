"""Torque channels: friction, a sensor's offset and gain found joint by joint against the
arm's rigid-body model ([GAZ-PANDA]'s Panda), and nothing found where there is none."""

from __future__ import annotations

import numpy as np
import pytest

from configs import CONFIGS_DIR
from diagnosis.diagnose import diagnose_tables
from diagnosis.report import summary_lines
from diagnosis.table import JointTable
from diagnosis.torque import motion
from diagnosis.torque_cases import payload_torques
from kinematics import ArmModel, load_robot_config

NOISE_NM = 0.02


@pytest.fixture(scope="module")
def panda() -> ArmModel:
    return ArmModel.from_config(load_robot_config(CONFIGS_DIR / "robots" / "franka_panda.toml"))


def _motion_of(panda: ArmModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tables' motion on their grid: positions and their derivatives (analytic)."""
    t = np.arange(0.0, 20.0, 0.001)
    mid = 0.5 * (panda.lower() + panda.upper())
    w = 0.6 * (np.arange(panda.dof) + 1)
    arg = np.outer(t, w) + np.arange(panda.dof)
    return mid + 0.4 * np.sin(arg), 0.4 * w * np.cos(arg), -0.4 * w * w * np.sin(arg)


def _tables(panda: ArmModel, extra) -> tuple[JointTable, JointTable]:  # type: ignore[no-untyped-def]
    """A smooth 20 s motion at 1 kHz; measured torques = the model's + ``extra``."""
    t = np.arange(0.0, 20.0, 0.001)
    q = _motion_of(panda)[0]
    rng = np.random.default_rng(4)
    q_meas = q + rng.normal(0.0, 1e-6, q.shape)
    tg, qg, qd, qdd = motion(t, q_meas)
    model = np.array([panda.inverse_dynamics(qg[k], qd[k], qdd[k]) for k in range(len(tg))])
    tau = model + extra(model, qd) + rng.normal(0.0, NOISE_NM, model.shape)
    qn = [f"q{i + 1}_rad" for i in range(panda.dof)]
    tn = [f"tau{i + 1}_nm" for i in range(panda.dof)]
    q_at = np.column_stack([np.interp(tg, t, q_meas[:, j]) for j in range(panda.dof)])
    expected = JointTable(t, qn, q)
    measured = JointTable(tg, qn + tn, np.hstack([q_at, tau]))
    return expected, measured


def test_friction_offset_and_gain_are_found_on_their_joints(panda) -> None:  # type: ignore[no-untyped-def]
    def extra(model, qd):  # type: ignore[no-untyped-def]
        out = np.zeros_like(model)
        out[:, 1] = 0.05 * model[:, 1]  # a 5 % gain error on joint 2's sensor
        out[:, 2] = 0.4 * np.tanh(qd[:, 2] / 0.01) + 0.3 * qd[:, 2]  # friction on joint 3
        out[:, 4] = 0.25  # an offset on joint 5
        return out

    expected, measured = _tables(panda, extra)
    diag = diagnose_tables(expected, measured, arm=panda)
    fits = {f["channel"]: f for f in diag.report["torques"]["channels"]}  # type: ignore[index]
    assert "inverse dynamics" in diag.report["torques"]["model"]  # type: ignore[index]
    assert fits["tau2_nm"]["terms"]["torque_scale"]["value"] == pytest.approx(1.05, rel=0.01)
    terms3 = fits["tau3_nm"]["terms"]
    assert terms3["coulomb_friction"]["value"] == pytest.approx(0.4, rel=0.15)
    assert terms3["viscous_friction"]["value"] == pytest.approx(0.3, rel=0.15)
    assert fits["tau5_nm"]["terms"]["torque_offset"]["value"] == pytest.approx(0.25, rel=0.05)
    for name in ("tau1_nm", "tau4_nm", "tau6_nm", "tau7_nm"):  # nothing there
        assert not fits[name]["terms"], (name, fits[name]["terms"])
    for f in fits.values():
        assert f["heldout_rms_after"] <= 1.2 * NOISE_NM * 1.1, f
    assert not [u for u in diag.report["unexplained"] if u["channel"].startswith("tau")]  # type: ignore[union-attr]
    assert any(line.startswith("torque tau3_nm: ") for line in summary_lines(diag))
    assert "payload" not in diag.report["torques"]  # type: ignore[operator]
    assert "latency_s" not in diag.report["torques"]  # type: ignore[operator]


def test_a_payload_on_the_flange_is_found_with_its_centre_of_mass(panda) -> None:  # type: ignore[no-untyped-def]
    """1.2 kg 60 mm out on the flange's z (and off its axis), its torques from the
    arm's inverse dynamics with the mass appended (not the regressor fitted)."""
    com = np.array([0.015, -0.01, 0.06])

    def extra(model, qd):  # type: ignore[no-untyped-def]
        return payload_torques(panda, *_motion_of(panda), 1.2, com)

    expected, measured = _tables(panda, extra)
    diag = diagnose_tables(expected, measured, arm=panda)
    payload = diag.report["torques"]["payload"]  # type: ignore[index]
    assert payload["mass_kg"]["value"] == pytest.approx(1.2, rel=0.03)
    lo, hi = payload["mass_kg"]["ci"]
    assert lo < payload["mass_kg"]["value"] < hi
    np.testing.assert_allclose(payload["com_m"]["value"], com, atol=0.003)
    assert payload["com_m"]["frame"] == "flange"
    fits = diag.report["torques"]["channels"]  # type: ignore[index]
    assert not [f for f in fits if f["terms"]], fits  # the payload explains them all
    for f in fits:
        assert f["heldout_rms_after"] <= 1.2 * NOISE_NM * 1.1, f
    assert diag.report["verdict"] == "mismatch"
    assert any(line.startswith("torque payload: 1.2") for line in summary_lines(diag))


def test_torques_without_a_model_are_said_to_be_not_diagnosed(panda) -> None:  # type: ignore[no-untyped-def]
    expected, measured = _tables(panda, lambda model, qd: np.zeros_like(model))
    diag = diagnose_tables(expected, measured)
    assert "torques" not in diag.report
    assert any("no expected torques" in w for w in diag.warnings)


def test_the_torque_bench_finds_exactly_its_hidden_terms_on_the_development_set() -> None:
    from diagnosis.score import DEV_SEED
    from diagnosis.torque_cases import run_torque_cases, torque_cases

    cases = torque_cases(DEV_SEED, quick=True)
    assert {c.name.split("/")[0] for c in cases} >= {"torque_scale", "coulomb_friction", "null"}
    score = run_torque_cases(cases)
    wrong = [(r.case.name, r.found) for r in score.results if not r.correct]
    assert not wrong, wrong
    assert score.param_error_median < 0.15


def test_a_torque_stream_that_lags_its_motion_is_found_as_one_latency(panda) -> None:  # type: ignore[no-untyped-def]
    """The torques read 12 ms after the motion (a drive's current filter), no other term."""
    t = np.arange(0.0, 20.0, 0.001)

    def extra(model, qd):  # type: ignore[no-untyped-def]
        late = np.column_stack([np.interp(t - 0.012, t, model[:, j]) for j in range(panda.dof)])
        return late - model

    expected, measured = _tables(panda, extra)
    diag = diagnose_tables(expected, measured, arm=panda)
    torques = diag.report["torques"]  # type: ignore[index]
    latency = torques["latency_s"]
    assert latency["value"] == pytest.approx(0.012, abs=0.0005)
    assert latency["ci"][0] < latency["value"] < latency["ci"][1]
    assert not [f for f in torques["channels"] if f["terms"]], torques["channels"]
    assert "payload" not in torques
    assert any(
        line.startswith("torque latency: the torques read 12") for line in summary_lines(diag)
    )
