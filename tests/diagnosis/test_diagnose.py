"""Sim-vs-real diagnosis (diagnosis/): each joint effect concealed in a simulated
recording is named and fitted, a null recording gives no finding, indistinguishable
effects are reported as ambiguous, and the written effects reproduce the recording."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from diagnosis.diagnose import Diagnosis, diagnose_arrays
from diagnosis.effects import Active, make_context, predict
from diagnosis.effects_file import load_effects, write_effects
from diagnosis.generate import (
    NOISE_RAD,
    Case,
    Recording,
    effects_of,
    gravity_function,
    load_arm,
    make_moves,
    simulate,
)
from diagnosis.locate import noise_floor
from sim.controller import RobotEffects

DURATION = 20.0


@pytest.fixture(scope="module")
def arm():  # type: ignore[no-untyped-def]
    return load_arm()


def _record(arm, truth: dict[str, object], seed: int = 5, window=None) -> tuple[Recording, list]:  # type: ignore[no-untyped-def]
    case = Case("t", seed, truth, window, DURATION)
    rng = np.random.default_rng(seed)
    moves = make_moves(arm, rng, DURATION)
    eff, timing = effects_of(case, arm.dof)
    return simulate(arm, moves, eff, timing, DURATION, rng, window_s=window), moves


def _diagnose(arm, rec: Recording) -> Diagnosis:  # type: ignore[no-untyped-def]
    return diagnose_arrays(
        rec.t_exp,
        rec.q_exp,
        rec.t_meas,
        rec.q_meas,
        rec.names,
        gravity_function(arm),  # type: ignore[arg-type]
    )


CASES = {
    "latency": (0.012, "latency_s"),
    "clock_drift": (-900.0, "drift_ppm"),
    "servo_lag": (0.025, "servo_lag_s"),
    "backlash": (0.004, "backlash_rad"),
    "gravity_sag": (3e-4, "gravity_compliance_rad_per_nm"),
}


@pytest.mark.parametrize("effect", list(CASES))
def test_each_effect_is_named_and_fitted(arm, effect: str) -> None:  # type: ignore[no-untyped-def]
    value, param = CASES[effect]
    rec, _ = _record(arm, {effect: value})
    r = _diagnose(arm, rec).report
    assert r["verdict"] == "mismatch"
    assert [f["effect"] for f in r["findings"]] == [effect], r["findings"]
    f = r["findings"][0]
    assert f["parameters"][param] == pytest.approx(value, rel=0.05)
    lo, hi = f["parameter_ci"][param]
    assert lo <= f["parameters"][param] <= hi
    assert f["heldout_rms_after"] <= 1.2 * f["noise_floor_rms"] < f["heldout_rms_before"]
    assert set(f) >= {"channels", "where", "rms_before", "rms_after", "evidence"}


def test_joint_offset_per_joint(arm) -> None:  # type: ignore[no-untyped-def]
    truth = [0.0, 0.003, 0.0, 0.0, -0.002, 0.0]
    rec, _ = _record(arm, {"joint_offset": truth})
    r = _diagnose(arm, rec).report
    assert [f["effect"] for f in r["findings"]] == ["joint_offset"]
    fitted = r["findings"][0]["parameters"]["joint_offset_rad"]
    assert np.allclose(list(fitted.values()), truth, atol=3e-5)


def test_effect_in_part_of_the_run_gets_its_window(arm) -> None:  # type: ignore[no-untyped-def]
    rec, _ = _record(arm, {"joint_offset": [0.0, 0.0, 0.004, 0.0, 0.0, 0.0]}, window=(6.3, 13.7))
    r = _diagnose(arm, rec).report
    f = r["findings"][0]
    assert f["effect"] == "joint_offset"
    a, b = f["where"]["effect_window_s"]
    assert a == pytest.approx(6.3, abs=0.05) and b == pytest.approx(13.7, abs=0.05)
    assert f["parameters"]["joint_offset_rad"]["q3_rad"] == pytest.approx(0.004, rel=0.05)


def test_null_recording_has_no_finding(arm) -> None:  # type: ignore[no-untyped-def]
    rec, _ = _record(arm, {}, seed=11)
    r = _diagnose(arm, rec).report
    assert r["verdict"] == "match" and not r["findings"] and not r["ambiguous"]
    assert r["noise_floor_rms"] == pytest.approx(NOISE_RAD, rel=0.1)


def test_latency_and_servo_lag_on_a_slow_trajectory_are_ambiguous() -> None:
    """A slow sinusoid: a 10 ms delay and a 10 ms first-order lag differ by ~1e-5 of
    the signal, far below the noise, so the tool must say it cannot tell."""
    t = np.arange(0.0, 40.0, 0.004)
    q = np.column_stack([0.5 * np.sin(2 * np.pi * 0.05 * t), 0.3 * np.cos(2 * np.pi * 0.04 * t)])
    rng = np.random.default_rng(3)
    ctx = make_context(t, q, t + 0.002)
    idx = np.arange(len(ctx.t))
    meas = predict(ctx, [Active("latency", np.array([0.01]))], idx)
    meas = meas + rng.normal(0.0, 1e-4, meas.shape)
    r = diagnose_arrays(t, q, ctx.t, meas, ["q1_rad", "q2_rad"]).report
    assert not r["findings"]
    (amb,) = r["ambiguous"]
    assert set(amb["effects"]) == {"latency", "servo_lag"}
    assert amb["fits"]["latency"]["parameters"]["latency_s"] == pytest.approx(0.01, rel=0.05)
    assert amb["fits"]["servo_lag"]["parameters"]["servo_lag_s"] == pytest.approx(0.01, rel=0.05)
    assert "gravity_sag not assessable" in " ".join(r["warnings"])


def test_noise_floor_from_second_differences_ignores_smooth_residuals() -> None:
    rng = np.random.default_rng(0)
    t = np.linspace(0, 10, 5000)
    smooth = 0.01 * np.sin(t)[:, None] + 0.002 * (t > 5)[:, None]  # a slow drift and a step
    r = smooth + rng.normal(0, 2e-4, (5000, 1))
    assert noise_floor(r)[0] == pytest.approx(2e-4, rel=0.05)


def test_written_effects_reproduce_the_recording(arm, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    truth = {"servo_lag": 0.02, "backlash": 0.003, "latency": 0.006}
    rec, moves = _record(arm, truth, seed=21)
    diag = _diagnose(arm, rec)
    assert {f["effect"] for f in diag.report["findings"]} == set(truth)
    path = tmp_path / "cell.toml"
    write_effects(diag, path, source="test")
    effects, timing = load_effects(path)
    assert effects.servo_lag_s == pytest.approx(0.02, rel=0.05)
    assert effects.backlash_rad == pytest.approx(0.003, rel=0.05)
    assert timing.latency_s == pytest.approx(0.006, rel=0.05)
    again = simulate(arm, moves, effects, timing, DURATION, rng=None)
    ideal = simulate(arm, moves, RobotEffects(), type(timing)(), DURATION, rng=None)
    noise = float(diag.report["noise_floor_rms"])
    rms_fit = float(np.sqrt(np.mean((rec.q_meas - again.q_meas) ** 2)))
    rms_ideal = float(np.sqrt(np.mean((rec.q_meas - ideal.q_meas) ** 2)))
    assert rms_fit <= 1.2 * noise < rms_ideal / 10


def test_backlash_on_one_joint_is_fitted_on_that_joint_alone(arm) -> None:  # type: ignore[no-untyped-def]
    truth = [0.0, 0.0, 0.006, 0.0, 0.0, 0.0]
    rec, _ = _record(arm, {"backlash": truth}, seed=31)
    r = _diagnose(arm, rec).report
    assert [f["effect"] for f in r["findings"]] == ["backlash"], r["findings"]
    f = r["findings"][0]
    assert f["joints"] == ["q3_rad"] and not f["tied"]
    fitted = f["parameters"]["backlash_rad"]
    assert fitted["q3_rad"] == pytest.approx(0.006, rel=0.15)
    assert all(v == 0.0 for k, v in fitted.items() if k != "q3_rad")
    assert not r["unexplained"] and r["verdict"] == "mismatch"


def test_a_servo_lag_of_its_own_on_each_joint_is_fitted_joint_by_joint(arm) -> None:  # type: ignore[no-untyped-def]
    truth = [0.010, 0.020, 0.030, 0.040, 0.050, 0.060]
    rec, _ = _record(arm, {"servo_lag": truth}, seed=33)
    r = _diagnose(arm, rec).report
    assert [f["effect"] for f in r["findings"]] == ["servo_lag"], r["findings"]
    f = r["findings"][0]
    assert not f["tied"] and len(f["joints"]) == 6
    fitted = list(f["parameters"]["servo_lag_s"].values())
    assert np.allclose(fitted, truth, rtol=0.15), fitted
    assert f["heldout_rms_after"] <= 1.2 * f["noise_floor_rms"]


def test_one_servo_lag_for_every_joint_stays_one_value(arm) -> None:  # type: ignore[no-untyped-def]
    rec, _ = _record(arm, {"servo_lag": 0.025}, seed=35)
    f = _diagnose(arm, rec).report["findings"][0]
    assert f["effect"] == "servo_lag" and f["tied"]
    assert f["parameters"]["servo_lag_s"] == pytest.approx(0.025, rel=0.05)


def test_written_per_joint_effects_reproduce_the_recording(arm, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    truth = {"backlash": [0.0, 0.004, 0.0, 0.0, 0.0, 0.0]}
    rec, moves = _record(arm, truth, seed=37)
    diag = _diagnose(arm, rec)
    path = tmp_path / "cell.toml"
    write_effects(diag, path, source="test")
    effects, timing = load_effects(path)
    assert isinstance(effects.backlash_rad, tuple) and len(effects.backlash_rad) == 6
    assert effects.backlash_rad[1] == pytest.approx(0.004, rel=0.15)
    again = simulate(arm, moves, effects, timing, DURATION, rng=None)
    noise = float(diag.report["noise_floor_rms"])
    assert float(np.sqrt(np.mean((rec.q_meas - again.q_meas) ** 2))) <= 1.2 * noise


def test_a_gravity_compliance_of_its_own_per_sagging_joint_is_fitted_there(arm) -> None:  # type: ignore[no-untyped-def]
    truth = [0.0, 2e-4, 9e-4, 0.0, 0.0, 0.0]
    rec, _ = _record(arm, {"gravity_sag": truth}, seed=39)
    r = _diagnose(arm, rec).report
    assert [f["effect"] for f in r["findings"]] == ["gravity_sag"], r["findings"]
    f = r["findings"][0]
    assert not f["tied"] and set(f["joints"]) <= {"q2_rad", "q3_rad"}
    fitted = f["parameters"]["gravity_compliance_rad_per_nm"]
    assert fitted["q2_rad"] == pytest.approx(2e-4, rel=0.15)
    assert fitted["q3_rad"] == pytest.approx(9e-4, rel=0.15)
