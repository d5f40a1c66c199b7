"""Rigid transforms: inverse and composition invariants."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from kinematics import apply_transform, invert_transform, make_transform, rpy_to_matrix

angle = st.floats(min_value=-np.pi, max_value=np.pi)
coord = st.floats(min_value=-10, max_value=10)


@given(angle, angle, angle, coord, coord, coord)
def test_a_T_b_times_b_T_a_is_identity(
    r: float, p: float, y: float, x: float, yy: float, z: float
) -> None:
    a_T_b = make_transform(rpy_to_matrix(r, p, y), np.array([x, yy, z]))
    np.testing.assert_allclose(a_T_b @ invert_transform(a_T_b), np.eye(4), atol=1e-12)
    rot = a_T_b[:3, :3]
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(rot), 1.0)


def test_rpy_convention_matches_ros() -> None:
    # yaw of +90 degrees turns x into y.
    np.testing.assert_allclose(rpy_to_matrix(0, 0, np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    # roll of +90 degrees turns y into z.
    np.testing.assert_allclose(rpy_to_matrix(np.pi / 2, 0, 0) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    pts = np.array([[1.0, 2.0, 3.0]])
    t = make_transform(np.eye(3), np.array([1.0, 0, 0]))
    np.testing.assert_allclose(apply_transform(t, pts), [[2.0, 2.0, 3.0]])


@pytest.mark.parametrize(
    "u", [(0, 0, 1), (1, 0, 0), (0, 0, -1), (0, 1e-12, -1), (0.3, -0.4, 0.866), (-1, -1, 0.2)]
)
def test_z_to_quaternion_turns_z_onto_the_axis(u: tuple[float, float, float]) -> None:
    from kinematics.transforms import quaternion_xyzw_to_matrix, z_to_quaternion_xyzw

    axis = np.asarray(u, dtype=float) / np.linalg.norm(u)
    q = z_to_quaternion_xyzw(axis)
    assert np.isclose(np.linalg.norm(q), 1.0)
    assert np.allclose(quaternion_xyzw_to_matrix(np.array(q)) @ [0.0, 0.0, 1.0], axis, atol=1e-9)
