"""The software robot's planned motion (``robot/motion_bound``): the bound it publishes
covers what the controller does, and a move starts only under an override that knew
of it."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.messages import SpeedOverride
from services.robot import DriverFeedback, RobotCore, RobotSettings, SimBusDriver
from sim.controller import ControllerSettings, Move, RobotController

from .test_robot import ROBOT, T0, FakeDriver, _move

MS = 1_000_000
VMAX = ROBOT.velocity_limits()
START = (0.0, 0.0, 0.0, 0.0, -1.0, 0.0)


class SyncDriver(FakeDriver):
    synchronized_ptp = True


def _core(driver: FakeDriver | None = None) -> tuple[RobotCore, FakeDriver]:
    d = driver or SyncDriver()
    d.fb = DriverFeedback(stamp_ns=T0, position_rad=START)
    return RobotCore(RobotSettings(), ROBOT, d), d


def _ov(t: int, bound_ns: int | None) -> SpeedOverride:
    return SpeedOverride(stamp_ns=t, scale=1.0, stop=False, seq=0, motion_bound_stamp_ns=bound_ns)


def test_the_bound_is_the_synchronized_move_and_covers_the_next() -> None:
    core, d = _core()
    assert core.motion_bound(T0) is None  # idle: any move could come
    core.on_command(_move("a", (0.4, 0.0, 0.0, 0.0, -1.0, 0.0), speed_fraction=0.5), T0)
    core.on_command(_move("b", (0.4, 0.3, 0.0, 0.0, -1.0, 0.0), speed_fraction=0.2), T0)
    bound = core.motion_bound(T0 + MS)
    assert bound is not None
    assert bound.names == tuple(j.name for j in ROBOT.joints)
    v = np.array(bound.velocity_bound_rad_s)
    # a moves joint 1 only, at half its limit; b joint 2 only, at a fifth of its limit
    assert v[0] == np.float64(0.5 * VMAX[0])
    assert v[1] == np.float64(0.2 * VMAX[1])
    assert not v[2:].any()
    assert bound.move_ids == (d.moves[0].move_id, "b")


def test_an_unsynchronized_driver_takes_every_joint_at_the_fraction() -> None:
    core, _ = _core(FakeDriver())
    core.on_command(_move("a", (0.4, 0.0, 0.0, 0.0, -1.0, 0.0), speed_fraction=0.5), T0)
    bound = core.motion_bound(T0 + MS)
    assert bound is not None
    assert np.allclose(bound.velocity_bound_rad_s, 0.5 * VMAX)


def test_a_move_waits_for_an_override_that_knew_of_it() -> None:
    core, d = _core()
    core.on_override(_ov(T0, None), T0)
    core.on_command(_move("a"), T0)
    assert len(d.moves) == 1  # the override assumed every joint at its limit: any move
    core.on_command(_move("b", (0.2,) * 6), T0)
    announced = core.motion_bound(T0 + 10 * MS)
    assert announced is not None and "b" in announced.move_ids
    # an override decided on a bound from before b was announced
    core.on_override(_ov(T0 + 11 * MS, T0 + 5 * MS), T0 + 11 * MS)
    d.finish(d.moves[0], T0 + 12 * MS)
    core.poll(T0 + 12 * MS)
    assert len(d.moves) == 1 and core.held_for_bound >= 1
    # the supervisor has used the bound that listed b
    core.on_override(_ov(T0 + 21 * MS, T0 + 10 * MS), T0 + 21 * MS)
    core.poll(T0 + 21 * MS)
    assert [m.goal_rad for m in d.moves][-1] == (0.2,) * 6


@settings(max_examples=25, deadline=None)
@given(
    goal=st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
    fraction=st.floats(0.05, 1.0),
)
def test_the_simulated_controller_never_exceeds_the_bound(
    goal: list[float], fraction: float
) -> None:
    """The bound the sim driver states is an upper bound of the controller's motion."""
    start = np.array(START)
    target = np.clip(start + np.array(goal), ROBOT.lower(), ROBOT.upper())
    driver = SimBusDriver(lambda _k, _m: None, "c", "o")
    bound = driver.move_speed_bound(start, target, fraction, VMAX)
    ctl = RobotController(
        q0=start,
        vmax=VMAX,
        amax=VMAX * 4.0,
        settings=ControllerSettings(require_override=False),
    )
    ctl.command(Move(goal_rad=target, speed_fraction=fraction, tag="t"))
    peak = np.zeros(6)
    for k in range(2000):
        state = ctl.step(T0 + k * 4 * MS)
        peak = np.maximum(peak, np.abs(state.qd_cmd))
        if ctl.idle and k > 2:
            break
    assert np.all(peak <= bound * (1 + 1e-9) + 1e-12), (peak, bound)
