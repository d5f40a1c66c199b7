"""The event handler: priority order, pause/resume authority, preemption by a stop,
every rejection reason, malformed payloads (counted, answered, nothing crashes), poses
solved by the closed-form IK, and a property test over random command streams."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus import InMemoryBus
from bus.messages import CommandResult, JointState, RobotCommand
from configs import CONFIGS_DIR
from kinematics import ArmModel, load_robot_config
from kinematics.ik_closed_form import ClosedFormIK
from kinematics.transforms import matrix_to_quaternion_xyzw
from services.event_handler import EventHandlerCore, EventHandlerSettings
from services.event_handler.node import EventHandlerNode
from services.runtime import ServiceContext

ROBOT = load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml")
IK = ClosedFormIK(ROBOT)
T0 = 1_800_000_000_000_000_000
SETTINGS = EventHandlerSettings(
    senders={"safety": "safety", "operator": "operator", "assembly": "program", "ar": "program"}
)
HOME = (0.0, 0.0, 0.0, 0.0, -1.57, 0.0)


def _core() -> EventHandlerCore:
    return EventHandlerCore(SETTINGS, ROBOT, IK)


def _cmd(sender: str, rid: str, kind: str = "move_joints", **kw: object) -> RobotCommand:
    if kind == "move_joints" and "goal_rad" not in kw:
        kw["goal_rad"] = HOME
    return RobotCommand(stamp_ns=T0, request_id=rid, sender=sender, kind=kind, **kw)  # type: ignore[arg-type]


class Cell:
    """The core plus a robot that finishes moves when told."""

    def __init__(self) -> None:
        self.core = _core()
        self.robot: list[RobotCommand] = []  # everything forwarded, in order
        self.results: dict[tuple[str, str], list[str]] = {}
        self.reasons: dict[tuple[str, str], str] = {}

    def take(self, outputs: list) -> None:  # type: ignore[type-arg]
        for stream, msg in outputs:
            if stream == "robot/command":
                self.robot.append(msg)
            else:
                assert stream == f"commands/{msg.sender}/result"
                self.results.setdefault((msg.sender, msg.request_id), []).append(msg.status)
                self.reasons[(msg.sender, msg.request_id)] = msg.reason

    def send(self, sender: str, rid: str, kind: str = "move_joints", **kw: object) -> list[str]:
        self.take(self.core.on_command(sender, _cmd(sender, rid, kind, **kw), T0))
        return self.results.get((sender, rid), [])

    def robot_reports(self, status: str = "done") -> None:
        """The robot finishes (or rejects) the move it has."""
        active = self.core.active
        assert active is not None
        res = CommandResult(
            stamp_ns=T0, request_id=active.robot_id, sender=active.cmd.sender, status=status
        )  # type: ignore[arg-type]
        self.take(self.core.on_robot_result(res, T0))

    def moves(self) -> list[str]:
        """The original ids of the moves forwarded, in order."""
        return [m.request_id.split("/", 1)[1] for m in self.robot if m.kind == "move_joints"]

    def confirm_controls(self) -> None:
        for m in self.robot:
            if m.kind in ("pause", "resume"):
                res = CommandResult(
                    stamp_ns=T0, request_id=m.request_id, sender=m.sender, status="done"
                )
                self.take(self.core.on_robot_result(res, T0))


def test_moves_go_one_at_a_time_highest_class_first() -> None:
    c = Cell()
    assert c.send("assembly", "p1") == ["accepted"]
    c.send("assembly", "p2")
    c.send("ar", "a1")
    c.send("operator", "o1")
    assert c.moves() == ["p1"]  # one at a time; p1 already running is not interrupted
    for _ in range(3):
        c.robot_reports("done")
    # o1 (operator) jumps the programs' queue; within a class, first come first served.
    assert c.moves() == ["p1", "o1", "p2", "a1"]
    c.robot_reports("done")
    assert c.results[("assembly", "p1")] == ["accepted", "done"]
    assert all(v[-1] == "done" for v in c.results.values())
    assert c.core.active is None and c.core.queued() == 0


def test_a_restarted_robot_fails_the_lost_move_and_gets_the_next() -> None:
    """Issue 26, row 9: after the robot's SIGKILL the handler waited for ever."""
    c = Cell()
    c.take(c.core.on_robot_heartbeat(100, T0))  # the robot as first seen
    c.send("assembly", "p1")
    c.send("assembly", "p2")
    c.take(c.core.on_robot_heartbeat(100, T0))  # the same process: nothing happens
    assert c.moves() == ["p1"] and c.results[("assembly", "p1")] == ["accepted"]
    c.take(c.core.on_robot_heartbeat(200, T0))  # a new process: p1 died with the old one
    assert c.results[("assembly", "p1")] == ["accepted", "rejected"]
    assert "restarted (process 100 -> 200)" in c.reasons[("assembly", "p1")]
    assert c.moves() == ["p1", "p2"] and c.core.counters.lost == 1
    c.robot_reports("done")
    assert c.results[("assembly", "p2")] == ["accepted", "done"]


def test_a_silent_robot_fails_the_move_in_flight_and_gets_the_next_once_heard() -> None:
    """Issue 26, row 9: a robot killed and never restarted left its move accepted for ever."""
    c = Cell()
    c.take(c.core.on_robot_heartbeat(100, T0))
    c.send("assembly", "p1")
    c.send("assembly", "p2")
    c.take(c.core.on_tick(T0 + int(4.9e9)))  # within robot_silence_s (5 s): nothing
    assert c.results[("assembly", "p1")] == ["accepted"]
    c.take(c.core.on_tick(T0 + int(5.1e9)))
    assert c.results[("assembly", "p1")] == ["accepted", "rejected"]
    assert "silent (no heartbeat for 5.1 s)" in c.reasons[("assembly", "p1")]
    assert c.moves() == ["p1"] and c.core.status()[0] == "degraded"  # p2 waits
    c.take(c.core.on_tick(T0 + int(9e9)))  # answered once
    assert c.results[("assembly", "p1")] == ["accepted", "rejected"]
    c.take(c.core.on_robot_heartbeat(100, T0 + int(9e9)))  # heard again: p2 goes to it
    assert c.moves() == ["p1", "p2"] and c.core.status()[0] == "ok"
    c.robot_reports("done")
    assert c.results[("assembly", "p2")] == ["accepted", "done"]


def test_a_program_cannot_resume_what_the_operator_paused() -> None:
    c = Cell()
    c.send("assembly", "p1")
    assert c.send("operator", "pause1", "pause") == ["accepted"]
    assert [m.kind for m in c.robot] == ["move_joints", "pause"]
    assert c.send("assembly", "r1", "resume") == ["rejected"]
    assert "paused by the operator class" in c.reasons[("assembly", "r1")]
    # A program may pause too (stopping is always allowed); the pause stays the operator's.
    c.send("assembly", "pause2", "pause")
    assert c.send("assembly", "r2", "resume") == ["rejected"]
    assert c.send("operator", "r3", "resume") == ["accepted"]
    assert c.robot[-1].kind == "resume"
    assert c.send("operator", "r4", "resume") == ["rejected"]  # not paused any more
    assert "not paused" in c.reasons[("operator", "r4")]
    c.confirm_controls()
    assert c.results[("operator", "pause1")] == ["accepted", "done"]
    assert c.results[("assembly", "p1")] == ["accepted"]  # held, not aborted


def test_a_program_may_resume_its_own_pause() -> None:
    c = Cell()
    c.send("assembly", "p", "pause")
    assert c.send("ar", "r", "resume") == ["accepted"]  # same class


def test_a_higher_stop_preempts_lower_motion_and_spares_higher() -> None:
    c = Cell()
    c.send("assembly", "p1")
    c.send("assembly", "p2")
    c.send("ar", "a1")
    c.send("operator", "o1")
    assert c.send("operator", "s", "stop") == ["done"]
    # p1 was running: the robot is told to cancel it; everything at or below operator goes.
    cancel = c.robot[-2] if c.robot[-1].kind == "move_joints" else c.robot[-1]
    assert cancel.kind == "cancel" and cancel.target_id.endswith("assembly/p1")
    assert c.results[("assembly", "p1")] == ["accepted", "preempted"]
    assert c.results[("assembly", "p2")] == ["accepted", "preempted"]
    assert c.results[("ar", "a1")] == ["accepted", "preempted"]
    assert c.results[("operator", "o1")] == ["accepted", "cancelled"]  # its own
    assert "stop 's' from operator" in c.reasons[("assembly", "p1")]
    # A program's stop does not touch the operator's motion.
    c.send("operator", "o2")
    c.send("assembly", "p3")
    assert c.send("assembly", "s2", "stop") == ["done"]
    assert c.results[("assembly", "p3")] == ["accepted", "cancelled"]
    assert c.core.active is not None and c.core.active.cmd.request_id == "o2"
    c.robot_reports("done")
    assert c.results[("operator", "o2")] == ["accepted", "done"]


def test_cancel_takes_only_the_senders_own() -> None:
    c = Cell()
    c.send("assembly", "p1")
    c.send("assembly", "p2")
    c.send("ar", "a1")
    assert c.send("ar", "k", "cancel", target_id="p2") == ["rejected"]  # not its own
    assert c.send("assembly", "k", "cancel", target_id="p2") == ["done"]
    assert c.results[("assembly", "p2")] == ["accepted", "cancelled"]
    assert c.send("assembly", "k2", "cancel") == ["done"]  # all of its own: the running p1
    assert c.results[("assembly", "p1")] == ["accepted", "cancelled"]
    assert c.moves() == ["p1", "a1"]  # a1 runs next


LIM = ROBOT.joints[1].upper_rad
REJECTIONS = {
    "unknown sender": ("intruder", {}),
    "empty request_id": ("assembly", {"rid": ""}),
    "does not match the key": ("assembly", {"sender_field": "operator"}),
    "outside its limits": ("assembly", {"goal_rad": (0.0, LIM + 1e-3, 0, 0, 0, 0)}),
    "the robot has 6 joints": ("assembly", {"goal_rad": (0.0,) * 7}),
    "goal_rad is not finite": ("assembly", {"goal_rad": (float("nan"), *HOME[1:])}),
    "speed_fraction = 0.0": ("assembly", {"speed_fraction": 0.0}),
    "speed_fraction = 1.5": ("assembly", {"speed_fraction": 1.5}),
    "speed_fraction = nan": ("assembly", {"speed_fraction": float("nan")}),
    "needs position_m and quaternion_xyzw": ("assembly", {"kind": "move_pose"}),
    "pose is not finite": (
        "assembly",
        {
            "kind": "move_pose",
            "position_m": (float("inf"), 0, 0.3),
            "quaternion_xyzw": (0, 0, 0, 1),
        },
    ),
    "unit quaternion": (
        "assembly",
        {"kind": "move_pose", "position_m": (0.4, 0, 0.3), "quaternion_xyzw": (0, 0, 0, 2.0)},
    ),
    "pose unreachable": (
        "assembly",
        {"kind": "move_pose", "position_m": (3.0, 0, 0.3), "quaternion_xyzw": (1, 0, 0, 0)},
    ),
    "no pending request": ("assembly", {"kind": "cancel", "target_id": "ghost"}),
    "not paused": ("assembly", {"kind": "resume"}),
}


@pytest.mark.parametrize("reason", sorted(REJECTIONS))
def test_each_bad_command_is_rejected_with_its_reason(reason: str) -> None:
    sender, kw = REJECTIONS[reason]
    kw = dict(kw)
    rid = str(kw.pop("rid", "r1"))
    sender_field = str(kw.pop("sender_field", sender))
    kind = str(kw.pop("kind", "move_joints"))
    if kind == "move_joints" and "goal_rad" not in kw:
        kw["goal_rad"] = HOME
    core = _core()
    cmd = RobotCommand(stamp_ns=T0, request_id=rid, sender=sender_field, kind=kind, **kw)  # type: ignore[arg-type]
    ((stream, res),) = core.on_command(sender, cmd, T0)
    assert stream == f"commands/{sender}/result"
    assert isinstance(res, CommandResult) and res.status == "rejected"
    assert reason in res.reason, res.reason
    assert res.request_id == rid
    assert core.active is None and core.queued() == 0


def test_duplicates_and_floods_are_rejected() -> None:
    c = Cell()
    c.send("assembly", "p1")
    assert c.send("assembly", "p1") == ["accepted", "rejected"]
    assert "already pending" in c.reasons[("assembly", "p1")]
    small = EventHandlerCore(
        EventHandlerSettings(senders={"p": "program"}, max_pending_per_sender=2), ROBOT, IK
    )
    outs = [small.on_command("p", _cmd("p", f"m{i}"), T0) for i in range(3)]
    assert outs[2][0][1].status == "rejected" and "already pending" in outs[2][0][1].reason


def test_a_pose_is_solved_by_the_closed_form_ik_near_the_previous_goal() -> None:
    arm = ArmModel.from_config(ROBOT)
    q_goal = np.array([0.3, 0.2, -0.3, 0.2, -1.0, 0.4])
    pose = arm.fk(q_goal)
    c = Cell()
    c.core.on_joint_state(JointState(stamp_ns=T0, names=("j",) * 6, position_rad=HOME))
    quat = matrix_to_quaternion_xyzw(pose[:3, :3])
    c.send("assembly", "m", "move_pose", position_m=tuple(pose[:3, 3]), quaternion_xyzw=quat)
    (fwd,) = c.robot
    assert fwd.kind == "move_joints"
    np.testing.assert_allclose(arm.fk(np.array(fwd.goal_rad)), pose, atol=1e-9)
    np.testing.assert_allclose(fwd.goal_rad, q_goal, atol=1e-6)  # the nearest branch


def test_settings_refuse_unknown_classes() -> None:
    with pytest.raises(ValueError, match="not a class"):
        EventHandlerSettings(senders={"x": "boss"})
    with pytest.raises(ValueError, match="lower-case"):
        EventHandlerSettings(senders={"Bad/Name": "program"})


def test_the_node_answers_malformed_payloads_and_counts_them() -> None:
    bus = InMemoryBus("t")
    ctx = ServiceContext(
        cell_id="t",
        instance="events",
        kind="event_handler",
        host="h",
        settings=SETTINGS,
        config_dir=CONFIGS_DIR,
    )
    node = EventHandlerNode(ctx, bus)
    got: list[CommandResult] = []
    bus.subscribe(bus.key("commands/*/result"), CommandResult, lambda _k, m: got.append(m))
    forwarded: list[RobotCommand] = []
    bus.subscribe(bus.key("robot/command"), RobotCommand, lambda _k, m: forwarded.append(m))
    # Deliver the way the run loop does (raw samples into on_raw), without its thread.
    bus.subscribe_raw(node.raw_inputs()[0], lambda s: node.publish_all(node.on_raw(s)))
    key = bus.key("commands/assembly")
    enc = "application/json;hricell.RobotCommand"
    for payload in (
        b"\xff garbage",
        b'{"stamp_ns": 1, "request_id": "bad1", "sender": "assembly", "kind": "fly"}',
        b'{"stamp_ns": 1, "request_id": "bad2", "sender": "assembly", "kind": "move_joints",'
        b' "goal_rad": [null, 0, 0, 0, 0, 0]}',
        b"[1, 2, 3]",
    ):
        bus.publish_raw(key, payload, enc)
    bus.publish_raw(key, b"{}", "application/json;hricell.Heartbeat")  # wrong schema
    bus.publish(key, _cmd("assembly", "ok"))
    assert [r.status for r in got] == ["rejected"] * 5 + ["accepted"]
    assert [r.request_id for r in got] == ["", "bad1", "bad2", "", "", "ok"]
    assert all(r.reason.startswith("malformed command") for r in got[:5])
    assert "$.kind" in got[1].reason and "$.goal_rad[0]" in got[2].reason
    assert bus.rejects.counts()[key] == 5
    assert [f.goal_rad for f in forwarded] == [HOME]
    assert node.core.counters.malformed == 5
    # Nested 200,000 deep, at the top and inside a field msgspec would skip: answered
    # as malformed (the stdlib's json.loads raised RecursionError and killed the node).
    deep = b"[" * 200_000 + b"]" * 200_000
    bus.publish_raw(key, deep, enc)
    bus.publish_raw(key, b'{"request_id": "d", "x": ' + deep + b"}", enc)
    assert [r.status for r in got[6:]] == ["rejected"] * 2
    assert "nested deeper than" in got[7].reason, got[7].reason
    assert node.core.counters.malformed == 7
    # A sender that is no plain key chunk has no key to be answered on: counted, no reply.
    for odd in ("commands/*", "commands/**", "commands/a/b"):
        bus.publish_raw(bus.key(odd), b"{}", enc)
    assert len(got) == 8
    assert bus.rejects.counts()[bus.key("commands/*")] == 1, bus.rejects.counts()


SENDERS = ("safety", "operator", "assembly", "ar")
KINDS = ("move_joints", "move_joints", "move_joints", "pause", "resume", "stop", "cancel", "done")


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(SENDERS), st.sampled_from(KINDS)), max_size=40))
def test_random_streams_keep_the_rules(events: list[tuple[str, str]]) -> None:
    c = Cell()
    rank = c.core.rank
    moves: set[tuple[str, str]] = set()
    for i, (sender, kind) in enumerate(events):
        if kind == "move_joints":
            moves.add((sender, f"r{i}"))
        if kind == "done":
            if c.core.active is not None:
                forwarded_before = len(c.robot)
                queued = [r for q in c.core.queues for r in q]
                c.robot_reports("done")
                new = [m for m in c.robot[forwarded_before:] if m.kind == "move_joints"]
                if new:  # the next move is from the highest class waiting
                    best = min(r.rank for r in queued)
                    assert rank[new[0].sender] == best
            continue
        paused_by = c.core.paused_by
        statuses = c.send(sender, f"r{i}", kind)
        if kind == "resume":
            allowed = paused_by is not None and rank[sender] <= paused_by
            assert statuses == (["accepted"] if allowed else ["rejected"])
        if kind == "pause":
            assert c.core.paused_by is not None and c.core.paused_by <= rank[sender]
    # Every request has at most one terminal status, and it is its last.
    terminal = {"rejected", "done", "preempted", "cancelled"}
    for statuses in c.results.values():
        assert sum(s in terminal for s in statuses) <= 1
        assert statuses[0] in ("accepted", "rejected", "done")
    # A move still "accepted" is exactly one the handler holds (queued or at the robot).
    still_open = {k for k in moves if c.results.get(k) == ["accepted"]}
    held = {(r.cmd.sender, r.cmd.request_id) for q in c.core.queues for r in q}
    if c.core.active is not None:
        held.add((c.core.active.cmd.sender, c.core.active.cmd.request_id))
    assert still_open == held
