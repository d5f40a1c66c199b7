"""Safety core, one pair: S_p terms against hand calculations, the closed-form override,
the braking table, and the override's monotonicity (hypothesis)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safety import (
    BrakingPoint,
    BrakingTable,
    SsmConfig,
    largest_safe_override,
    protective_distance_m,
    protective_terms,
)

# The hand calculation below is constructed here, with its values documented: no
# published SSM worked example with every term (robot speed, stopping table,
# uncertainties) was found to copy. The values follow ISO/TS 15066's formula and
# common parameter choices: v_h = 1.6 m/s (ISO 13855 walking speed), T_r = 0.1 s,
# a robot that stops in 0.3 s over at most 0.25 m from full speed (1 m/s toward the
# person), C = 0.1 m, Z_d = 3 sigma with sigma = 2 cm, Z_r = 2 cm.
SSM = SsmConfig(
    reaction_time_s=0.1,
    default_human_speed_m_s=1.6,
    intrusion_distance_m=0.1,
    robot_position_uncertainty_m=0.02,
)
ONE_ROW = BrakingTable.from_points(
    (BrakingPoint(speed_fraction=1.0, stopping_time_s=0.3, stopping_distance_m=0.25),)
)


def test_terms_match_the_hand_calculation() -> None:
    # At override 0.5 the robot moves at 0.5 m/s toward the person (v_ref = 1 m/s).
    # T_s = 0.3 s (held below the table's first row); S_s = min(0.5 * 0.25 (chord from
    # rest), 0.5 m/s * 0.3 s) = 0.125 m.
    # S_h = 1.6 * (0.1 + 0.3) = 0.64; S_r = 0.5 * 0.1 = 0.05;
    # S_p = 0.64 + 0.05 + 0.125 + 0.1 + 0.06 + 0.02 = 0.995 m.
    t = protective_terms(
        0.5,
        human_speed_m_s=1.6,
        human_uncertainty_m=3 * 0.02,
        robot_reference_speed_m_s=1.0,
        robot_measured_speed_m_s=0.5,
        measured_speed_fraction=0.5,
        ssm=SSM,
        braking=ONE_ROW,
    )
    assert t.s_h_m == pytest.approx(0.64)
    assert t.s_r_m == pytest.approx(0.05)
    assert t.s_s_m == pytest.approx(0.125)
    assert (t.c_m, t.z_d_m, t.z_r_m) == pytest.approx((0.1, 0.06, 0.02))
    assert t.t_s_s == pytest.approx(0.3)
    assert t.total_m == pytest.approx(0.995)


def test_override_solves_the_linear_piece_by_hand() -> None:
    # Robot at rest (v_m = 0): S_p(o) = 1.6 (0.1 + 0.3) + 0.1 o + min(0.25 o, 0.3 o)
    # + (0.1 + 0.06 + 0.02) = 0.82 + 0.35 o. At S = 0.9 m: o = 0.08 / 0.35.
    o = largest_safe_override(
        0.9,
        human_speed_m_s=1.6,
        human_uncertainty_m=0.06,
        robot_reference_speed_m_s=1.0,
        ssm=SSM,
        braking=ONE_ROW,
    )
    assert o == pytest.approx(0.08 / 0.35)


def test_override_solves_the_quadratic_piece_by_hand() -> None:
    # T_s = 0.1 + 0.4 phi, table distance = phi (m): with v_ref = 1 m/s, v_h = 1 m/s,
    # T_r = 0.1 s and C = Z = 0:
    #   table:   S_p(o) = (0.1 + 0.1 + 0.4 o) + 0.1 o + o       = 0.2 + 1.5 o
    #   product: S_p(o) = 0.2 + 0.4 o + 0.1 o + o (0.1 + 0.4 o) = 0.2 + 0.6 o + 0.4 o^2
    # At S = 0.8 the table allows 0.4, the product (smaller S_s) the root of
    # 0.4 o^2 + 0.6 o - 0.6 = 0, o = (-0.6 + sqrt(0.36 + 0.96)) / 0.8.
    table = BrakingTable.from_points(
        (
            BrakingPoint(speed_fraction=0.0, stopping_time_s=0.1, stopping_distance_m=0.0),
            BrakingPoint(speed_fraction=1.0, stopping_time_s=0.5, stopping_distance_m=1.0),
        )
    )
    ssm = SsmConfig(reaction_time_s=0.1, intrusion_distance_m=0.0, robot_position_uncertainty_m=0)
    kw = dict(
        human_speed_m_s=1.0,
        human_uncertainty_m=0.0,
        robot_reference_speed_m_s=1.0,
        ssm=ssm,
        braking=table,
    )
    o = largest_safe_override(0.8, **kw)  # type: ignore[arg-type]
    expected = (-0.6 + math.sqrt(0.36 + 0.96)) / 0.8
    assert o == pytest.approx(expected, rel=1e-9)
    assert protective_distance_m(expected, **kw) == pytest.approx(0.8)  # type: ignore[arg-type]


def test_a_robot_too_fast_for_the_separation_needs_a_stop() -> None:
    # Already moving at 1 m/s toward the person, 0.5 m away: no override helps.
    o = largest_safe_override(
        0.5,
        human_speed_m_s=1.6,
        human_uncertainty_m=0.06,
        robot_reference_speed_m_s=1.0,
        robot_measured_speed_m_s=1.0,
        measured_speed_fraction=1.0,
        ssm=SSM,
        braking=ONE_ROW,
    )
    assert o is None


def test_braking_table_never_underestimates_a_delay_and_constant_deceleration() -> None:
    # Stops of a robot with a 50 ms delay and 5 m/s² at 2 m/s full speed, sampled at
    # the standard's 33 / 66 / 100 %.
    def stop(phi: float) -> tuple[float, float]:
        v = 2.0 * phi
        return 0.05 + v / 5.0, v * 0.05 + v * v / 10.0

    rows = tuple(
        BrakingPoint(speed_fraction=p, stopping_time_s=stop(p)[0], stopping_distance_m=stop(p)[1])
        for p in (0.33, 0.66, 1.0)
    )
    table = BrakingTable.from_points(rows)
    for k in range(0, 121):
        phi = k / 100
        t, d = stop(phi)
        assert table.stopping_time_s(phi) >= t - 1e-12
        assert table.stopping_distance_m(phi) >= d - 1e-12


pair = st.fixed_dictionaries(
    {
        "human_speed_m_s": st.floats(0.0, 3.0),
        "human_uncertainty_m": st.floats(0.0, 0.3),
        "robot_reference_speed_m_s": st.floats(0.0, 5.0),
        "robot_measured_speed_m_s": st.floats(0.0, 3.0),
        "measured_speed_fraction": st.floats(0.0, 1.0),
    }
)
TABLE = BrakingTable.from_points(
    (
        BrakingPoint(speed_fraction=0.0, stopping_time_s=0.05, stopping_distance_m=0.0),
        BrakingPoint(speed_fraction=0.4, stopping_time_s=0.12, stopping_distance_m=0.2),
        BrakingPoint(speed_fraction=1.0, stopping_time_s=0.25, stopping_distance_m=0.8),
    )
)


@settings(max_examples=200, deadline=None)
@given(pair, st.floats(0.0, 3.0), st.floats(0.0, 1.0), st.floats(0.0, 2.0))
def test_override_never_rises_when_the_person_comes_closer_or_moves_faster(
    kw: dict[str, float], separation_m: float, closer_m: float, faster_m_s: float
) -> None:
    def override(sep: float, v_h: float) -> float:
        o = largest_safe_override(sep, **{**kw, "human_speed_m_s": v_h}, ssm=SSM, braking=TABLE)  # type: ignore[arg-type]
        return -1.0 if o is None else o

    base = override(separation_m, kw["human_speed_m_s"])
    assert override(separation_m - closer_m, kw["human_speed_m_s"]) <= base + 1e-12
    assert override(separation_m, kw["human_speed_m_s"] + faster_m_s) <= base + 1e-12


@settings(max_examples=200, deadline=None)
@given(pair, st.floats(0.0, 3.0))
def test_override_is_the_largest_that_keeps_s_p_within_the_separation(
    kw: dict[str, float], separation_m: float
) -> None:
    o = largest_safe_override(separation_m, **kw, ssm=SSM, braking=TABLE)  # type: ignore[arg-type]
    if o is None:
        assert protective_distance_m(0.0, **kw, ssm=SSM, braking=TABLE) > separation_m  # type: ignore[arg-type]
        return
    assert 0.0 <= o <= 1.0
    assert protective_distance_m(o, **kw, ssm=SSM, braking=TABLE) <= separation_m + 1e-9  # type: ignore[arg-type]
    if o < 1.0:
        above = min(1.0, o + 1e-6)
        assert protective_distance_m(above, **kw, ssm=SSM, braking=TABLE) > separation_m - 1e-9  # type: ignore[arg-type]
