"""Channels as the diagnosis reads them: units from their names, quantised streams
(their noise floor never below the rounding noise), and frozen streams named
unexplained instead of fitted or called a match."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from diagnosis.channels import check_channel, resolution, unit_of
from diagnosis.diagnose import diagnose_arrays
from diagnosis.report import summary_lines
from diagnosis.unexplained import EXIT_CODES

RATE_HZ = 100.0
DURATION_S = 30.0


def _smooth(t: np.ndarray, k: int, amplitude: float) -> np.ndarray:
    return amplitude * (np.sin(0.7 * t + k) + 0.4 * np.sin(1.9 * t + 2 * k))


def _streams(names: list[str], amplitude: float, seed: int = 1):  # type: ignore[no-untyped-def]
    t = np.arange(0.0, DURATION_S, 1.0 / RATE_HZ)
    e = np.column_stack([_smooth(t, k, amplitude) for k in range(len(names))])
    rng = np.random.default_rng(seed)
    return t, e, e + rng.normal(0.0, amplitude * 1e-4, e.shape)


def test_units_come_from_the_column_suffix() -> None:
    assert unit_of("q3_rad").format(0.00123) == "1.23 mrad"
    assert unit_of("x_m").format(0.00123) == "1.23 mm"
    assert unit_of("tau2_nm").format(1.5) == "1.5 N m"
    assert unit_of("qd1_rad_s").si == "rad/s" and unit_of("gripper").si == ""


@settings(max_examples=60, deadline=None)
@given(
    step=st.floats(1e-7, 1e-2),
    seed=st.integers(0, 2**16),
    counts=st.integers(50, 5000),
)
def test_a_quantised_stream_gives_its_step_and_a_continuous_one_none(
    step: float, seed: int, counts: int
) -> None:
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.normal(0.0, step * counts / 100, 4000))
    assert resolution(x) == 0.0
    q = np.round(x / step) * step
    if len(np.unique(q)) >= 3:
        assert resolution(q) == pytest.approx(step, rel=1e-6)


def test_a_quantised_log_keeps_its_floor_at_the_rounding_noise_and_prints_millimetres() -> None:
    """A KUKA-like log: tool positions in 0.01 mm steps, the measured one 12 ms late."""
    names, step = ["x_m", "y_m", "z_m"], 1e-5
    t, e, _ = _streams(names, 0.2)
    late = np.column_stack([np.interp(t - 0.012, t, e[:, j]) for j in range(3)])
    # Text with five decimals, as a controller writes metres to 0.01 mm.
    meas = np.array([[float(f"{v:.5f}") for v in row] for row in late])
    exp = np.array([[float(f"{v:.5f}") for v in row] for row in e])
    diag = diagnose_arrays(t, exp, t, meas, names)
    r = diag.report
    floor = step / math.sqrt(12.0)
    assert set(r["quantised"]) == set(names)  # type: ignore[arg-type]
    for name, sigma in r["noise_floor_per_channel"].items():  # type: ignore[attr-defined]
        assert sigma >= floor * math.sqrt(2) * (1 - 1e-9), name  # both streams rounded
    assert r["units"] == dict.fromkeys(names, "m")
    lines = "\n".join(summary_lines(diag))
    assert "mrad" not in lines and " mm" in lines, lines
    latency = [f for f in r["findings"] if f["effect"] == "latency"]  # type: ignore[union-attr]
    assert latency and latency[0]["parameters"]["latency_s"] == pytest.approx(0.012, abs=1e-3)


def test_an_expected_channel_frozen_while_measured_moves_is_unexplained_not_fitted() -> None:
    names = [f"q{i}_rad" for i in range(1, 5)]
    t, e, m = _streams(names, 0.5)
    e[:, 2] = 0.3  # the setpoint of q3 is frozen; the joint moves
    diag = diagnose_arrays(t, e, t, m, names)
    r = diag.report
    left = r["unexplained"]
    assert [u["channel"] for u in left] == ["q3_rad"], left  # type: ignore[index]
    assert "expected frozen while measured moves" in left[0]["evidence"]  # type: ignore[index]
    assert not any("q3_rad" in f["channels"] for f in r["findings"])  # type: ignore[union-attr]
    assert r["verdict"] == "mismatch, unexplained" and EXIT_CODES[r["verdict"]] == 3
    assert any(line.startswith("unexplained: q3_rad:") for line in summary_lines(diag))


def test_a_joint_that_never_moved_against_one_swinging_is_not_a_match() -> None:
    names = ["q1_rad", "q2_rad"]
    t, e, m = _streams(names, 1.0)
    m[:, 1] = np.random.default_rng(3).normal(0.0, 1e-3, len(t))  # never moved
    check = check_channel("q2_rad", e[:, 1], m[:, 1])
    assert check.still == "measured" and not check.comparable
    r = diagnose_arrays(t, e, t, m, names).report
    assert r["verdict"] == "mismatch, unexplained"
    assert "measured frozen while expected moves" in r["unexplained"][0]["evidence"]  # type: ignore[index]


def test_matching_streams_stay_a_match_and_equal_constants_are_not_unexplained() -> None:
    names = ["q1_rad", "q2_rad", "q3_rad"]
    t, e, m = _streams(names, 0.5, seed=7)
    e[:, 2] = m[:, 2] = 0.25  # a joint held still in both, at the same angle
    r = diagnose_arrays(t, e, t, m, names).report
    assert r["verdict"] == "match" and not r["unexplained"] and not r["findings"], r


def test_the_bench_generates_and_scores_quantised_and_frozen_streams() -> None:
    from diagnosis.generate import bench_cases, load_arm
    from diagnosis.score import DEV_SEED, run_case

    arm = load_arm()
    cases = [
        c for c in bench_cases(DEV_SEED, arm.dof, quick=True) if c.quantum_rad or c.unexplained
    ]
    assert {c.name for c in cases} == {
        "quantised14/null", "quantised14/latency", "quantised16/null", "quantised16/latency",
        "frozen/null/0", "frozen/joint_offset",
    }  # fmt: skip
    for c in cases:
        r = run_case(arm, c)
        assert r.correct, (c.name, r.found, r.unexplained)
        assert r.unexplained == c.unexplained


def test_camera_cases_are_scored_with_nothing_expected_unexplained() -> None:
    from diagnosis.mcap_cases import CameraCase
    from diagnosis.score import CaseResult, Score

    case = CameraCase("depth_offset/low", 1, {"depth_offset": {"offset_m": 0.01}})
    right = CaseResult(case, ["depth_offset"], [], {}, 1.0, 1.0, 0.2)  # type: ignore[arg-type]
    wrong = CaseResult(case, ["depth_offset"], [], {}, 1.0, 1.0, 0.2, unexplained=["q1_rad"])  # type: ignore[arg-type]
    assert right.correct and not right.stream and not wrong.correct
    assert "depth_offset/low" in Score([right, wrong]).table()
