"""The software robot: its core against a fake driver (commands in order, the override
applied and never exceeded, a protective stop when overrides stop), and the
simulator's bus command path (moves reach their goals, pause, cancel)."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from bus import InMemoryBus
from bus.messages import DriverCommand, JointState, RobotCommand, RobotStatus, SpeedOverride
from configs import CONFIGS_DIR
from kinematics import load_robot_config
from services.robot import DriverFeedback, DriverMove, RobotCore, RobotDriver, RobotSettings
from services.robot.core import MAX_WINDOW
from services.robot.node import RobotNode
from services.runtime import ServiceContext
from sim.controller import ControllerSettings
from sim.engine import CellSim
from sim.scene import SimSettings

from ..conftest import wait_until

ROBOT = load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml")
T0 = 1_800_000_000_000_000_000
MS = 1_000_000


@dataclass
class FakeDriver(RobotDriver):
    """Records every call; feedback is set by the test."""

    watchdog_s: float = 0.1
    moves: list[DriverMove] = field(default_factory=list)
    calls: list[str] = field(default_factory=list)
    overrides: list[tuple[float, bool, int]] = field(default_factory=list)
    fb: DriverFeedback | None = None

    @classmethod
    def create(cls, ctx: object) -> FakeDriver:  # type: ignore[override]
        return cls()

    def send_move(self, move: DriverMove) -> None:
        self.moves.append(move)
        self.calls.append(f"move {move.move_id}")

    def pause(self) -> None:
        self.calls.append("pause")

    def resume(self) -> None:
        self.calls.append("resume")

    def cancel(self) -> None:
        self.calls.append("cancel")

    def set_speed_override(self, scale: float, stop: bool, stamp_ns: int) -> None:
        self.overrides.append((scale, stop, stamp_ns))

    def protective_stop(self, stamp_ns: int) -> None:
        self.overrides.append((0.0, True, stamp_ns))

    def feedback(self) -> DriverFeedback | None:
        return self.fb

    def finish(self, move: DriverMove, t: int) -> None:
        self.fb = DriverFeedback(stamp_ns=t, done_id=move.move_id)


def _core(**kw: object) -> tuple[RobotCore, FakeDriver]:
    d = FakeDriver()
    return RobotCore(RobotSettings(**kw), ROBOT, d), d  # type: ignore[arg-type]


def _move(
    rid: str, goal: tuple[float, ...] = (0.1, 0, 0, 0, -1.0, 0), **kw: object
) -> RobotCommand:
    return RobotCommand(
        stamp_ns=T0,
        request_id=rid,
        sender="program",
        kind="move_joints",
        goal_rad=goal,
        **kw,  # type: ignore[arg-type]
    )


def _ctl(rid: str, kind: str, target: str = "") -> RobotCommand:
    return RobotCommand(stamp_ns=T0, request_id=rid, sender="op", kind=kind, target_id=target)  # type: ignore[arg-type]


def _ov(t: int, scale: float, stop: bool = False) -> SpeedOverride:
    return SpeedOverride(stamp_ns=t, scale=0.0 if stop else scale, stop=stop, seq=0)


def test_commands_run_one_at_a_time_in_order_and_report_done() -> None:
    core, d = _core()
    out = core.on_command(_move("a"), T0) + core.on_command(_move("b", (0.2,) * 6), T0)
    assert [(r.request_id, r.status) for r in out] == [("a", "accepted"), ("b", "accepted")]
    assert [m.goal_rad for m in d.moves] == [(0.1, 0, 0, 0, -1.0, 0)]  # b waits for a
    assert core.poll(T0 + MS) == []  # not done yet
    d.finish(d.moves[0], T0 + 2 * MS)
    res = core.poll(T0 + 3 * MS)
    assert [(r.request_id, r.status) for r in res] == [("a", "done")]
    assert len(d.moves) == 2 and d.moves[1].goal_rad == (0.2,) * 6
    # A stale done id (the previous move's) never completes the next one.
    assert core.poll(T0 + 4 * MS) == []
    d.finish(d.moves[1], T0 + 5 * MS)
    assert [r.status for r in core.poll(T0 + 6 * MS)] == ["done"]
    assert core.current is None and not core.queue


def test_invalid_moves_are_rejected_with_a_reason() -> None:
    core, d = _core()
    lim = ROBOT.joints[1].upper_rad
    cases = {
        "outside its limits": _move("x", (0.0, lim + 0.01, 0, 0, 0, 0)),
        "not finite": _move("x", (float("nan"),) * 6),
        "the robot has 6 joints": _move("x", (0.0,) * 5),
        "speed_fraction": _move("x", speed_fraction=1.5),
    }
    for reason, cmd in cases.items():
        (res,) = core.on_command(cmd, T0)
        assert res.status == "rejected" and reason in res.reason, (reason, res.reason)
    assert core.on_command(_ctl("c", "cancel", "nope"), T0)[0].status == "rejected"
    assert not d.moves


def test_pause_resume_cancel_and_stop_reach_the_driver() -> None:
    core, d = _core()
    core.on_command(_move("a"), T0)
    core.on_command(_move("b"), T0)
    core.on_command(_move("c"), T0)
    assert core.on_command(_ctl("p", "pause"), T0)[0].status == "done"
    assert core.on_command(_ctl("r", "resume"), T0)[0].status == "done"
    out = core.on_command(_ctl("k", "cancel", "a"), T0)  # the running one
    assert [(r.request_id, r.status) for r in out] == [("a", "cancelled"), ("k", "done")]
    assert d.calls[:5] == ["cancel", "move 1:a", "pause", "resume", "cancel"]  # a clean start
    assert d.moves[-1].move_id.endswith(":b")  # the next starts at once, after the cancel
    out = core.on_command(_ctl("s", "stop"), T0)
    assert {(r.request_id, r.status) for r in out} == {
        ("b", "cancelled"),
        ("c", "cancelled"),
        ("s", "done"),
    }
    assert d.calls[-1] == "cancel" and core.current is None and not core.queue


def test_the_most_restrictive_fresh_override_is_applied_and_a_late_stop_at_once() -> None:
    core, d = _core()  # deadline 0.1 s
    core.on_override(_ov(T0, 0.6), T0 + MS)
    assert d.overrides[-1] == (0.6, False, T0)
    core.on_override(_ov(T0 + 5 * MS, 1.0), T0 + 6 * MS)  # faster, newer: 0.6 still fresh
    assert d.overrides[-1] == (0.6, False, T0 + 5 * MS)
    # A stop stamped before what is held, arriving late (issue 26, row 1): at once.
    core.on_override(_ov(T0 + 2 * MS, 0.0, stop=True), T0 + 7 * MS)
    assert d.overrides[-1] == (0.0, True, T0 + 5 * MS)
    core.tick(T0 + 101 * MS)  # the 0.6 is stale, the stop is not: still stopped
    assert d.overrides[-1][:2] == (0.0, True)
    core.tick(T0 + 103 * MS)  # the stop is stale too: the 1.0 (stamped 5 ms) alone
    assert d.overrides[-1] == (1.0, False, T0 + 5 * MS)
    core.on_override(_ov(T0 + 10 * MS + int(1e9), 1.0), T0 + 12 * MS)  # 1 s in the future
    assert core.refused_overrides == 1
    core.on_override(_ov(T0 - int(1e9), 1.0), T0 + 12 * MS)  # stale on arrival: nothing
    assert len(core.window) == 1 and d.overrides[-1] == (1.0, False, T0 + 5 * MS)
    # A stop stale on arrival still stops, at once and for one deadline from its arrival.
    core.on_override(_ov(T0 - int(1e9), 0.0, stop=True), T0 + 20 * MS)
    assert d.overrides[-1][:2] == (0.0, True) and core.late_stops == 1
    core.tick(T0 + 119 * MS)
    assert d.overrides[-1][:2] == (0.0, True)


def test_a_flood_of_overrides_is_a_stop() -> None:
    core, d = _core()
    for k in range(MAX_WINDOW + 1):
        core.on_override(_ov(T0 + k * 100, 1.0), T0 + k * 100)
    assert d.overrides[-1][:2] == (0.0, True)


def test_override_silence_is_a_protective_stop_within_the_deadline() -> None:
    core, d = _core(override_deadline_s=0.1)
    core.tick(T0)
    assert d.overrides[-1][1] and core.stopped_for == "no speed override yet"
    core.on_override(_ov(T0, 0.8), T0)
    t = T0
    while t <= T0 + 300 * MS:
        core.tick(t)
        scale, stop, _ = d.overrides[-1]
        if t - T0 <= 100 * MS:
            assert (scale, stop) == (0.8, False)
        else:  # past the deadline, at the first tick
            assert stop and scale == 0.0 and core.stopped_for == "speed override stale"
        t += 10 * MS
    assert core.status(t)[0] == "degraded"


def test_without_a_supervisor_full_speed_until_the_first_override_then_required() -> None:
    core, d = _core(require_override=False)
    core.tick(T0)
    assert d.overrides[-1] == (1.0, False, T0)
    core.on_override(_ov(T0, 0.3), T0)
    core.tick(T0 + 50 * MS)
    assert d.overrides[-1][:2] == (0.3, False)
    core.tick(T0 + 200 * MS)
    assert d.overrides[-1][:2] == (0.0, True)  # overrides seen once: now required


#: One override event: ms since the previous event, its stamp relative to now (ms,
#: late or a little ahead), scale, stop.
_EVENT = st.tuples(
    st.integers(min_value=0, max_value=60),
    st.integers(min_value=-150, max_value=15),
    st.floats(min_value=0.0, max_value=1.0),
    st.booleans(),
)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(st.booleans(), _EVENT), min_size=1, max_size=60))
def test_never_faster_than_the_most_restrictive_fresh_override(events: list[tuple]) -> None:  # type: ignore[type-arg]
    core, d = _core(override_deadline_s=0.1, max_future_s=0.01)
    t = T0
    taken: list[SpeedOverride] = []
    for is_override, (gap, rel, scale, stop) in events:
        t += gap * MS
        n = len(d.overrides)
        if is_override:
            msg = _ov(t + rel * MS, scale, stop)
            if rel <= 10:
                taken.append(msg)
            core.on_override(msg, t)
        else:
            core.tick(t)
        fresh = [o for o in taken if t - o.stamp_ns <= 100 * MS]
        for applied_scale, applied_stop, _ in d.overrides[n:]:
            if not fresh:
                assert applied_stop and applied_scale == 0.0
            else:
                assert applied_scale <= min(o.scale for o in fresh)
                assert applied_stop or not any(o.stop for o in fresh)


@settings(max_examples=80, deadline=None)
@given(
    st.lists(_EVENT, min_size=1, max_size=40),
    st.lists(st.tuples(st.booleans(), _EVENT), max_size=40),
)
def test_a_forged_or_delayed_stream_never_speeds_the_robot_past_the_supervisors(
    supervisor: list[tuple],
    others: list[tuple],  # type: ignore[type-arg]
) -> None:
    """Issue 26, row 1: the supervisor's stream alone, against the same stream with any
    other (forged, delayed, ahead-stamped) interleaved: never faster, at any tick the
    supervisor's stream is fresh. (Without it, the robot alone stops and the mixed one
    runs on whatever else it gets: only identities tell a forger from a supervisor,
    docs/security.md.)"""
    own, d_own = _core(override_deadline_s=0.1, max_future_s=0.01)
    mixed, d_mixed = _core(override_deadline_s=0.1, max_future_s=0.01)
    timeline: list[tuple[int, str, SpeedOverride | None]] = []
    t = T0
    for gap, rel, scale, stop in supervisor:
        t += gap * MS
        timeline.append((t, "supervisor", _ov(t + min(rel, 0) * MS, scale, stop)))
    t = T0
    for is_override, (gap, rel, scale, stop) in others:
        t += gap * MS
        timeline.append((t, "forger", _ov(t + rel * MS, scale, stop) if is_override else None))
    for t, who, msg in sorted(timeline, key=lambda e: (e[0], e[1])):
        if msg is not None:
            if who == "supervisor":
                own.on_override(msg, t)
            mixed.on_override(msg, t)
        own.tick(t)
        mixed.tick(t)
        if own.held(t) is None:
            continue
        scale_own = 0.0 if d_own.overrides[-1][1] else d_own.overrides[-1][0]
        scale_mixed = 0.0 if d_mixed.overrides[-1][1] else d_mixed.overrides[-1][0]
        assert scale_mixed <= scale_own + 1e-12, (t, who, msg)


def _bus_sim(**controller: object) -> CellSim:
    settings = SimSettings(
        command_source="bus",
        cameras=(),
        controller=ControllerSettings(require_override=False, **controller),  # type: ignore[arg-type]
    )
    return CellSim(settings, CONFIGS_DIR)


def _statuses(sim: CellSim, until_ns: int) -> list[RobotStatus]:
    return [o.msg for o in sim.advance(until_ns) if isinstance(o.msg, RobotStatus)]


def test_the_sim_takes_moves_from_the_bus_and_reaches_their_goals_in_order() -> None:
    sim = _bus_sim()
    assert not sim.cycle_moves  # no cycle of its own
    assert _statuses(sim, int(0.5e9))[-1].request_id == ""
    np.testing.assert_allclose(sim.controller.q_cmd, sim.settings.q_home_rad)  # idle: still
    a = (0.5, 0.3, -0.2, 0.4, -1.2, 0.3)
    b = (-0.4, 0.1, 0.2, -0.3, -1.0, -0.5)
    sim.command(DriverCommand(stamp_ns=0, action="move", request_id="a", goal_rad=a, tag="A"))
    sim.command(DriverCommand(stamp_ns=0, action="move", request_id="b", goal_rad=b))
    seen: list[str] = []
    t = int(0.5e9)
    while sim.controller.done_id != "b":
        t += int(0.05e9)
        for s in _statuses(sim, t):
            if s.done_id and (not seen or seen[-1] != s.done_id):
                seen.append(s.done_id)
        assert t < 10e9, "the moves never finished"
    assert seen == ["a", "b"]
    np.testing.assert_allclose(sim.controller.q_cmd, b, atol=1e-12)


def test_the_sim_pauses_on_the_path_and_cancels_from_where_it_stopped() -> None:
    sim = _bus_sim()
    goal = (1.5, 0.0, 0.0, 0.0, -1.57, 0.0)
    sim.command(DriverCommand(stamp_ns=0, action="move", request_id="a", goal_rad=goal))
    _statuses(sim, int(0.3e9))
    sim.command(DriverCommand(stamp_ns=0, action="pause"))
    st = _statuses(sim, int(0.8e9))
    assert st[-1].paused and not st[-1].moving and st[-1].request_id == "a"
    held = sim.controller.q_cmd.copy()
    assert 0.0 < held[0] < 1.5
    _statuses(sim, int(1.3e9))
    np.testing.assert_array_equal(sim.controller.q_cmd, held)  # holding
    sim.command(DriverCommand(stamp_ns=0, action="resume"))
    _statuses(sim, int(1.45e9))
    sim.command(DriverCommand(stamp_ns=0, action="cancel"))
    back = (0.0, 0.0, 0.0, 0.0, -1.57, 0.0)
    sim.command(DriverCommand(stamp_ns=0, action="move", request_id="b", goal_rad=back))
    t = int(1.45e9)
    while sim.controller.done_id != "b":
        t += int(0.05e9)
        _statuses(sim, t)
        assert t < 10e9
    # "a" was cancelled, never done; "b" started from where the arm slowed to a halt.
    np.testing.assert_allclose(sim.controller.q_cmd, back, atol=1e-12)


def test_the_node_relays_overrides_to_the_driver_and_stops_when_they_end() -> None:
    bus = InMemoryBus("t")
    ctx = ServiceContext(
        cell_id="t",
        instance="robot",
        kind="robot",
        host="h",
        settings=RobotSettings(),
        heartbeat_period_s=0.05,
        config_dir=CONFIGS_DIR,
    )
    node = RobotNode(ctx, bus)
    relayed: list[SpeedOverride] = []
    bus.subscribe(bus.key("robot/driver/override"), SpeedOverride, lambda _k, m: relayed.append(m))
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
    thread.start()
    try:
        wait_until(lambda: len(relayed) >= 3, 5, "ticks")
        assert all(m.stop for m in relayed)  # nothing from the supervisor yet
        quiet = threading.Event()

        def supervisor() -> None:
            while not quiet.is_set():
                now = time.time_ns()
                bus.publish(bus.key("safety/speed_override"), _ov(now, 0.4))
                time.sleep(0.01)

        feeder = threading.Thread(target=supervisor, daemon=True)
        feeder.start()
        wait_until(lambda: relayed[-1].scale == 0.4 and not relayed[-1].stop, 5, "the override")
        quiet.set()
        feeder.join(5)
        wait_until(lambda: relayed[-1].stop, 1, "a protective stop once they end")
    finally:
        stop.set()
        thread.join(5)


def test_a_controller_state_stamped_ahead_is_refused_and_the_real_ones_kept() -> None:
    """Issue 26, row 4: one robot/status stamped an hour ahead hid every real one."""
    from services.robot.driver import SimBusDriver

    d = SimBusDriver(lambda _k, _m: None, "c", "o", max_future_s=0.01)

    def status(stamp: int, done: str) -> RobotStatus:
        return RobotStatus(stamp_ns=stamp, speed_scale=0.0, moving=False, protective_stop=False,
                           done_id=done)  # fmt: skip

    d.on_status(status(T0 + 3600 * 10**9, "forged"), T0)
    d.on_joint_state(JointState(stamp_ns=T0 + 3600 * 10**9, names=(), position_rad=()), T0)
    d.on_status(status(T0 + 5 * MS, "a"), T0)  # 5 ms ahead: within the skew allowed
    d.on_status(status(T0 + 10 * MS, "b"), T0 + 10 * MS)
    fb = d.feedback()
    assert fb is not None and (fb.stamp_ns, fb.done_id) == (T0 + 10 * MS, "b")
    assert d.refused_ahead == 2
