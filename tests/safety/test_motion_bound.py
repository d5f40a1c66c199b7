"""The robot's planned motion as the bound on its speed toward a person: a fresh bound
below the limits allows more speed; a stale, malformed or excessive one allows no more
than the limits do; the simulated controller's bound holds over its moves (hypothesis)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from safety import SafetyCore
from sim.controller import ControllerSettings, Move, RobotController
from tests.safety.test_core import CONFIG, MS, ROBOT, T0, joints, person, skeletons

LIMITS = np.array([j.velocity_rad_s for j in ROBOT.joints])


def _target(bound: np.ndarray | None, age_ms: int = 0, x_m: float = 1.3) -> tuple[float, int]:
    """The allowed override with a person at ``x_m`` and the given bound (None: none)."""
    core = SafetyCore(CONFIG, ROBOT)
    t = T0
    core.step(
        t,
        skeletons=skeletons(t, person(x_m)),
        joint_state=joints(t),
        motion_bound=None if bound is None else (t - age_ms * MS, bound),
    )
    return core.status.target, core.motion_bound_refused


def test_a_fresh_planned_bound_allows_more_and_never_more_than_the_limits() -> None:
    limits, _ = _target(None)
    slow, _ = _target(0.1 * LIMITS)
    assert limits < slow <= 1.0  # the planned move is slower than every joint at its limit
    assert _target(10.0 * LIMITS)[0] == limits  # clipped to the limits
    assert _target(0.1 * LIMITS, age_ms=200)[0] == limits  # stale: the limits


def test_a_malformed_bound_is_refused_counted_and_the_limits_used() -> None:
    limits, _ = _target(None)
    for bad in (np.full(5, 0.1), np.array([np.nan, 0, 0, 0, 0, 0]), -0.1 * LIMITS):
        target, refused = _target(bad)
        assert target == limits and refused == 1, bad


@settings(max_examples=25, deadline=None)
@given(
    goals=st.lists(st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6), min_size=2, max_size=3),
    fraction=st.floats(0.05, 1.0),
)
def test_the_controllers_bound_holds_over_its_moves(
    goals: list[list[float]], fraction: float
) -> None:
    c = RobotController(
        q0=np.zeros(6),
        vmax=LIMITS,
        amax=np.array([j.acceleration_rad_s2 for j in ROBOT.joints]),
        settings=ControllerSettings(require_override=False),
    )
    assert c.speed_bound_rad_s() is None  # idle, nothing queued: not known
    for g in goals:
        c.command(Move(goal_rad=np.array(g), speed_fraction=fraction))
    for k in range(3000):
        bound = c.speed_bound_rad_s()
        state = c.step(T0 + k * 8 * MS)
        if bound is not None:
            assert np.all(np.abs(state.qd_cmd) <= bound + 1e-9), (k, state.qd_cmd, bound)
        if c.idle and not c.queue:
            break
