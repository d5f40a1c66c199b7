"""The robot-driver conformance suite (docs/robot-interface.md, "The driver API").

Every driver passes these, whatever its controller: a rig pairs the driver with its
controller (the simulator, an RTDE emulator, a plug-in's own) on one simulated
clock. The suite plays the software robot: it sends moves and feeds the override
every 10 ms (or stops feeding it), steps the rig, and reads only what the driver
reports (:meth:`RobotDriver.feedback`, :meth:`RobotDriver.state_messages`).

What a driver must do:

- a move reaches its goal and reports it done, moves run in the order sent;
- at an override below 1 the controller's speed scale never exceeds it;
- a stop (``set_speed_override(0, True)``) halts the arm within its stopping time and
  reports a protective stop; moves run again after an override without the stop;
- without ``set_speed_override`` for ``watchdog_s`` the arm stops by itself;
- ``cancel`` drops what was sent, and a move sent after it runs from where it stopped;
- feedback stamps never go back; a driver that publishes its state (a real
  controller's) gives a ``robot/joint_state`` at every tick, with its joint names.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from bus.messages import JointState
from services.robot.driver import DriverFeedback, DriverMove, RobotDriver

__all__ = ["CHECKS", "Rig", "Run"]

MS = 1_000_000
#: The software robot's tick (the override's period), ns.
TICK_NS = 10 * MS
#: Joint speed below which the arm counts as still, rad/s.
STILL_RAD_S = 1e-3


class Rig(Protocol):
    """A driver and its controller on one clock (nanoseconds from 0)."""

    driver: RobotDriver
    #: The arm's joints at the start, rad.
    q0: tuple[float, ...]
    #: Joint names, in the driver's order.
    names: tuple[str, ...]

    def advance(self, t_ns: int) -> None:
        """Run the controller to ``t_ns`` and hand the driver what it reports."""


@dataclass
class Run:
    """Drives a rig and keeps what the driver reported."""

    rig: Rig
    t_ns: int = 0
    feedback: list[DriverFeedback] = field(default_factory=list)
    published: list[tuple[int, str, object]] = field(default_factory=list)

    def until(
        self,
        t_end_ns: int,
        override: tuple[float, bool] | None = (1.0, False),
        stop_when: Callable[[DriverFeedback], bool] | None = None,
    ) -> DriverFeedback | None:
        """Tick to ``t_end_ns`` feeding ``override`` (None: none at all); returns the
        feedback that met ``stop_when`` (None if none did)."""
        d = self.rig.driver
        while self.t_ns < t_end_ns:
            self.t_ns += TICK_NS
            if override is not None:
                d.set_speed_override(override[0], override[1], self.t_ns)
            self.rig.advance(self.t_ns)
            d.poll(self.t_ns)
            for stream, msg in d.state_messages(self.t_ns):
                self.published.append((self.t_ns, stream, msg))
            fb = d.feedback()
            if fb is not None:
                self.feedback.append(fb)
                if stop_when is not None and stop_when(fb):
                    return fb
        return None


def _still(fb: DriverFeedback) -> bool:
    return bool(fb.velocity_rad_s) and max(abs(v) for v in fb.velocity_rad_s) < STILL_RAD_S


def _moving(fb: DriverFeedback) -> bool:
    return bool(fb.velocity_rad_s) and max(abs(v) for v in fb.velocity_rad_s) > 0.02


def _goal(rig: Rig, delta: float) -> tuple[float, ...]:
    q = np.asarray(rig.q0, dtype=float)
    return tuple(float(v) for v in q + np.array([delta, -0.5 * delta, 0.5 * delta, 0, 0, 0]))


def check_moves_reach_their_goals_in_order(rig: Rig) -> None:
    run = Run(rig)
    run.until(200 * MS)
    a, b = _goal(rig, 0.4), _goal(rig, -0.2)
    rig.driver.send_move(DriverMove("m1", a, 0.5, "first"))
    rig.driver.send_move(DriverMove("m2", b, 0.5, "second"))
    fb = run.until(20_000 * MS, stop_when=lambda f: f.done_id == "m2")
    assert fb is not None, "the second move never reported done"
    done = [f.done_id for f in run.feedback if f.done_id]
    assert "m1" in done and done.index("m1") < done.index("m2"), done
    np.testing.assert_allclose(fb.position_rad, b, atol=2e-3)


def check_the_override_bounds_the_speed_scale(rig: Rig) -> None:
    run = Run(rig)
    run.until(200 * MS)
    rig.driver.send_move(DriverMove("slow", _goal(rig, 1.2), 0.2))
    run.until(1_500 * MS, override=(0.3, False))
    late = [f.speed_scale for f in run.feedback[-50:]]
    assert late and max(late) <= 0.3 + 1e-6, late
    assert any(_moving(f) for f in run.feedback[-50:]), "the arm did not move at 0.3"


def check_a_stop_halts_the_arm_and_moves_resume_after_it(rig: Rig) -> None:
    run = Run(rig)
    run.until(200 * MS)
    goal = _goal(rig, 1.2)
    rig.driver.send_move(DriverMove("long", goal, 1.0))
    assert run.until(3_000 * MS, stop_when=_moving) is not None, "the arm never moved"
    t_stop = run.t_ns
    fb = run.until(t_stop + 1_000 * MS, override=(0.0, True), stop_when=_still)
    assert fb is not None, "the arm did not come to rest within 1 s of the stop"
    assert fb.protective_stop, "a stop must be reported as a protective stop"
    run.until(run.t_ns + 300 * MS, override=(0.0, True))
    assert all(_still(f) for f in run.feedback[-20:]), "the arm moved under the stop"
    fb = run.until(run.t_ns + 20_000 * MS, stop_when=lambda f: f.done_id == "long")
    assert fb is not None, "the move did not finish after the stop was lifted"
    np.testing.assert_allclose(fb.position_rad, goal, atol=2e-3)


def check_the_watchdog_stops_the_arm_without_overrides(rig: Rig) -> None:
    run = Run(rig)
    run.until(200 * MS)
    rig.driver.send_move(DriverMove("long", _goal(rig, 1.2), 1.0))
    assert run.until(3_000 * MS, stop_when=_moving) is not None, "the arm never moved"
    silent_from = run.t_ns
    budget_ns = int((rig.driver.watchdog_s + 1.0) * 1e9)
    fb = run.until(silent_from + budget_ns, override=None, stop_when=_still)
    assert fb is not None, (
        f"no override for {budget_ns / 1e9:.2f} s (watchdog {rig.driver.watchdog_s} s) "
        "and the arm still moves"
    )


def check_cancel_drops_the_moves_sent(rig: Rig) -> None:
    run = Run(rig)
    run.until(200 * MS)
    rig.driver.send_move(DriverMove("c1", _goal(rig, 1.2), 0.5))
    rig.driver.send_move(DriverMove("c2", _goal(rig, -1.0), 0.5))
    assert run.until(3_000 * MS, stop_when=_moving) is not None, "the arm never moved"
    rig.driver.cancel()
    assert run.until(run.t_ns + 2_000 * MS, stop_when=_still) is not None, "cancel: still moving"
    run.until(run.t_ns + 500 * MS)
    assert not [f for f in run.feedback if f.done_id in ("c1", "c2")], "a cancelled move finished"
    here = run.feedback[-1].position_rad
    nxt = tuple(float(v) for v in np.asarray(here) + np.array([0.1, 0, 0, 0, 0, 0]))
    rig.driver.send_move(DriverMove("c3", nxt, 0.5))
    fb = run.until(run.t_ns + 10_000 * MS, stop_when=lambda f: f.done_id == "c3")
    assert fb is not None, "a move after cancel did not run"
    np.testing.assert_allclose(fb.position_rad, nxt, atol=2e-3)


def check_feedback_stamps_never_go_back_and_state_is_published(rig: Rig) -> None:
    run = Run(rig)
    rig.driver.send_move(DriverMove("s1", _goal(rig, 0.3), 0.5))
    run.until(2_000 * MS)
    stamps = [f.stamp_ns for f in run.feedback]
    assert stamps, "no feedback at all"
    assert all(b >= a for a, b in itertools.pairwise(stamps)), "a stamp went back"
    joint_states = [(t, m) for t, s, m in run.published if s == "robot/joint_state"]
    if run.published:  # a driver publishing its controller's state does so every tick
        ticks = {t for t, _ in joint_states}
        assert len(ticks) >= 0.9 * (run.t_ns // TICK_NS), (len(ticks), run.t_ns // TICK_NS)
        for _, m in joint_states:
            assert isinstance(m, JointState) and m.names == rig.names


CHECKS: tuple[Callable[[Rig], None], ...] = (
    check_moves_reach_their_goals_in_order,
    check_the_override_bounds_the_speed_scale,
    check_a_stop_halts_the_arm_and_moves_resume_after_it,
    check_the_watchdog_stops_the_arm_without_overrides,
    check_cancel_drops_the_moves_sent,
    check_feedback_stamps_never_go_back_and_state_is_published,
)
