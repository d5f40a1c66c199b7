"""The event handler's core: commands from several applications in, validated commands
to the software robot out, in priority order, with a result for every request.

Senders are named by their key (``commands/<sender>``) and mapped to a priority
class in the config (``safety > operator > program`` by default). The rules:

- A move (``move_joints``, or ``move_pose`` solved by the closed-form IK) that
  passes the checks is ``accepted`` and queued in its class. One move at a time is
  at the robot; when it is ``done`` the next is taken from the highest non-empty
  class, first come first served within a class. A move in progress is never
  interrupted by a move: only a pause or a stop interrupts.
- ``pause`` from anyone holds the robot on its path (stopping is always allowed);
  the pause belongs to the highest class that paused. ``resume`` is refused unless
  the sender's class is at least the holder's: a program cannot resume what the
  operator paused.
- ``stop`` aborts the move in progress and every queued move of the sender's class
  and below (the sender's own are ``cancelled``, the others ``preempted``); moves of
  higher classes are untouched.
- ``cancel`` aborts one of the sender's own requests (``target_id``), or all of them.
- Anything malformed or out of range is ``rejected`` with the reason, to the sender.

Time comes from the caller; nothing here reads a clock or does I/O.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bus.messages import CommandResult, JointState, RobotCommand
from kinematics.errors import JointLimitError, KinematicsError
from kinematics.ik_closed_form import ClosedFormIK
from kinematics.robot_config import RobotConfig
from kinematics.transforms import quaternion_xyzw_to_matrix
from services.event_handler.settings import EventHandlerSettings

__all__ = ["EventHandlerCore", "Output"]

Array = NDArray[np.float64]
#: What the core hands back: ``(stream, message)``, the stream without the cell prefix.
Output = tuple[str, RobotCommand | CommandResult]

_MOVES = ("move_joints", "move_pose")


@dataclass
class _Request:
    cmd: RobotCommand
    rank: int  # 0 = the highest class
    robot_id: str  # the id it has at the robot (unique over the handler's life)
    base_T_tool: Array | None = None  # move_pose: solved when forwarded
    goal: tuple[float, ...] = ()


@dataclass
class _Counters:
    accepted: int = 0
    rejected: int = 0
    malformed: int = 0
    forwarded: int = 0
    done: int = 0
    preempted: int = 0
    cancelled: int = 0
    lost: int = 0


class EventHandlerCore:
    """Validates, prioritises and forwards commands; reports what became of each.

    Args:
        settings: The handler's settings.
        robot: The robot description.
        ik: The closed-form IK of ``robot`` (built from it if not given).
    """

    def __init__(
        self, settings: EventHandlerSettings, robot: RobotConfig, ik: ClosedFormIK | None = None
    ) -> None:
        self.settings = settings
        self.robot = robot
        self.ik = ik if ik is not None else ClosedFormIK(robot)
        self.lower = robot.lower() + settings.joint_margin_rad
        self.upper = robot.upper() - settings.joint_margin_rad
        self.rank = {s: settings.classes.index(c) for s, c in settings.senders.items()}
        self.queues: list[deque[_Request]] = [deque() for _ in settings.classes]
        self.active: _Request | None = None
        self.paused_by: int | None = None
        self.q_now: Array | None = None
        self.q_last_goal: Array | None = None
        self._controls: dict[str, _Request] = {}  # forwarded pause/resume awaiting the robot
        self._pending: dict[str, set[str]] = {}  # sender -> its queued or running request ids
        self._n = 0
        self.counters = _Counters()
        self.robot_pid: int | None = None
        #: When the software robot's heartbeat was last heard (ns), and whether it has
        #: been silent for longer than ``robot_silence_s`` since.
        self.robot_heard_ns: int | None = None
        self.robot_silent = False

    # --- inputs ---------------------------------------------------------------------
    def on_joint_state(self, msg: JointState) -> None:
        """The robot's joints: the IK reference for poses when no move is queued."""
        if len(msg.position_rad) == self.robot.dof:
            self.q_now = np.asarray(msg.position_rad, dtype=float)

    def on_malformed(self, sender: str, request_id: str, reason: str, now_ns: int) -> list[Output]:
        """A payload on ``commands/<sender>`` that did not decode: tell the sender."""
        self.counters.malformed += 1
        return [self._reply(sender, request_id, "rejected", f"malformed command: {reason}", now_ns)]

    def on_command(self, sender: str, cmd: RobotCommand, now_ns: int) -> list[Output]:
        """A command that arrived on ``commands/<sender>``."""
        reason = self._check_common(sender, cmd)
        if not reason and cmd.kind in _MOVES:
            reason = self._check_move(cmd)
        if reason:
            return [self._reject(sender, cmd.request_id, reason, now_ns)]
        rank = self.rank[sender]
        if cmd.kind in _MOVES:
            return self._on_move(sender, cmd, rank, now_ns)
        if cmd.kind == "pause":
            return self._on_pause(sender, cmd, rank, now_ns)
        if cmd.kind == "resume":
            return self._on_resume(sender, cmd, rank, now_ns)
        if cmd.kind == "stop":
            return self._on_stop(sender, cmd, rank, now_ns)
        return self._on_cancel(sender, cmd, now_ns)

    def on_robot_result(self, res: CommandResult, now_ns: int) -> list[Output]:
        """A result from the software robot (``robot/result``)."""
        out: list[Output] = []
        active = self.active
        if active is not None and res.request_id == active.robot_id:
            if res.status in ("done", "rejected"):
                self.active = None
                self._finish(active)
                if res.status == "done":
                    self.counters.done += 1
                    if active.goal:
                        self.q_last_goal = np.asarray(active.goal)
                else:
                    self.counters.rejected += 1
                out.append(self._reply_to(active, res.status, res.reason, now_ns))
                out += self._forward(now_ns)
            return out
        ctl = self._controls.get(res.request_id)
        if ctl is not None and res.status in ("done", "rejected"):
            del self._controls[res.request_id]
            out.append(self._reply_to(ctl, res.status, res.reason, now_ns))
        return out  # cancellations of what we aborted, acceptances: nothing to tell

    def on_robot_heartbeat(self, pid: int, now_ns: int) -> list[Output]:
        """The software robot's process id, from its heartbeat. A new one means it
        restarted: the move and the controls it held are gone with the old process
        (it cancels what the controller still had), so they are answered ``rejected``
        with the reason, and the next move goes to the new robot."""
        old, self.robot_pid = self.robot_pid, pid
        self.robot_heard_ns = now_ns
        was_silent, self.robot_silent = self.robot_silent, False
        if old is not None and pid != old:
            return self._lose(f"the software robot restarted (process {old} -> {pid})", now_ns)
        return self._forward(now_ns) if was_silent else []  # heard again: what waited goes

    def on_tick(self, now_ns: int) -> list[Output]:
        """The periodic check: a robot silent for ``robot_silence_s`` lost its move."""
        heard = self.robot_heard_ns
        limit_ns = int(self.settings.robot_silence_s * 1e9)
        if self.robot_silent or heard is None or now_ns - heard <= limit_ns:
            return []
        self.robot_silent = True
        silent_s = (now_ns - heard) / 1e9
        return self._lose(
            f"the software robot is silent (no heartbeat for {silent_s:.1f} s)", now_ns
        )

    def _lose(self, cause: str, now_ns: int) -> list[Output]:
        """The move and the controls the robot held are gone: answer them ``rejected``
        with ``cause``, and send the next move unless the robot is silent."""
        why = f"{cause}: not completed"
        out: list[Output] = []
        active = self.active
        if active is not None:
            self.active = None
            self._finish(active)
            self.counters.lost += 1
            out.append(self._reply_to(active, "rejected", why, now_ns))
        for rid, ctl in list(self._controls.items()):
            del self._controls[rid]
            out.append(self._reply_to(ctl, "rejected", why, now_ns))
        return out + self._forward(now_ns)

    # --- checks ---------------------------------------------------------------------
    def _check_common(self, sender: str, cmd: RobotCommand) -> str:
        if sender not in self.rank:
            known = ", ".join(sorted(self.rank))
            return f"unknown sender {sender!r} (known: {known})"
        if cmd.sender != sender:
            return f"sender {cmd.sender!r} does not match the key's {sender!r}"
        if not cmd.request_id:
            return "empty request_id"
        if cmd.request_id in self._pending.get(sender, ()):
            return f"request_id {cmd.request_id!r} is already pending"
        if len(self._pending.get(sender, ())) >= self.settings.max_pending_per_sender:
            return f"{self.settings.max_pending_per_sender} requests already pending"
        return ""

    def _check_move(self, cmd: RobotCommand) -> str:
        sf = cmd.speed_fraction
        if not (math.isfinite(sf) and 0.0 < sf <= 1.0):
            return f"speed_fraction = {sf}, must be in (0, 1]"
        if cmd.kind == "move_joints":
            return self._check_goal(cmd.goal_rad)
        if cmd.position_m is None or cmd.quaternion_xyzw is None:
            return "move_pose needs position_m and quaternion_xyzw"
        values = (*cmd.position_m, *cmd.quaternion_xyzw)
        if not all(math.isfinite(v) for v in values):
            return "pose is not finite"
        norm = math.sqrt(sum(v * v for v in cmd.quaternion_xyzw))
        if abs(norm - 1.0) > self.settings.quaternion_tolerance:
            return f"quaternion_xyzw has norm {norm:.6f}, must be a unit quaternion"
        try:
            self._solve(self._pose(cmd), self._reference())
        except KinematicsError as exc:
            return f"pose unreachable: {exc}"
        return ""

    def _check_goal(self, goal: tuple[float, ...]) -> str:
        dof = self.robot.dof
        if len(goal) != dof:
            return f"goal_rad has {len(goal)} values, the robot has {dof} joints"
        if not all(math.isfinite(v) for v in goal):
            return "goal_rad is not finite"
        q = np.asarray(goal, dtype=float)
        for i in np.flatnonzero((q < self.lower) | (q > self.upper)):
            j = self.robot.joints[int(i)]
            return (
                f"{j.name} goal {q[i]:.4f} rad outside its limits "
                f"[{self.lower[i]:.4f}, {self.upper[i]:.4f}]"
            )
        return ""

    def _pose(self, cmd: RobotCommand) -> Array:
        assert cmd.position_m is not None and cmd.quaternion_xyzw is not None
        quat = np.asarray(cmd.quaternion_xyzw, dtype=float)
        t = np.eye(4)
        t[:3, :3] = quaternion_xyzw_to_matrix(quat / np.linalg.norm(quat))
        t[:3, 3] = cmd.position_m
        return t

    def _reference(self) -> Array:
        """Where the next move starts: the goal of the move at the robot, else the joints
        now (else the last goal reached)."""
        if self.active is not None and self.active.goal:
            return np.asarray(self.active.goal)
        if self.q_now is not None:
            return self.q_now
        if self.q_last_goal is not None:
            return self.q_last_goal
        return np.clip(np.zeros(self.robot.dof), self.lower, self.upper)

    def _solve(self, base_T_tool: Array, q_ref: Array) -> tuple[float, ...]:
        q = self.ik.nearest(base_T_tool, q_ref).q
        reason = self._check_goal(tuple(float(v) for v in q))
        if reason:  # inside the robot's limits but not the margin
            raise JointLimitError(reason)
        return tuple(float(v) for v in q)

    # --- actions --------------------------------------------------------------------
    def _on_move(self, sender: str, cmd: RobotCommand, rank: int, now_ns: int) -> list[Output]:
        req = self._new(cmd, rank)
        if cmd.kind == "move_pose":
            req.base_T_tool = self._pose(cmd)
        else:
            req.goal = tuple(float(v) for v in cmd.goal_rad)
        self.queues[rank].append(req)
        self._pending.setdefault(sender, set()).add(cmd.request_id)
        self.counters.accepted += 1
        return [self._reply_to(req, "accepted", "", now_ns), *self._forward(now_ns)]

    def _on_pause(self, sender: str, cmd: RobotCommand, rank: int, now_ns: int) -> list[Output]:
        self.paused_by = rank if self.paused_by is None else min(self.paused_by, rank)
        return self._control(cmd, rank, "pause", now_ns)

    def _on_resume(self, sender: str, cmd: RobotCommand, rank: int, now_ns: int) -> list[Output]:
        if self.paused_by is None:
            return [self._reject(sender, cmd.request_id, "the robot is not paused", now_ns)]
        if rank > self.paused_by:
            holder = self.settings.classes[self.paused_by]
            return [
                self._reject(
                    sender,
                    cmd.request_id,
                    f"paused by the {holder} class; {self.settings.classes[rank]} "
                    f"sender {sender!r} cannot resume it",
                    now_ns,
                )
            ]
        self.paused_by = None
        return self._control(cmd, rank, "resume", now_ns)

    def _on_stop(self, sender: str, cmd: RobotCommand, rank: int, now_ns: int) -> list[Output]:
        why = f"stop {cmd.request_id!r} from {sender}"
        out, n = self._abort(lambda r: r.rank >= rank, sender, why, now_ns)
        out += self._forward(now_ns)
        out.append(self._reply(sender, cmd.request_id, "done", f"{n} moves aborted", now_ns))
        return out

    def _on_cancel(self, sender: str, cmd: RobotCommand, now_ns: int) -> list[Output]:
        target = cmd.target_id
        why = f"cancel {cmd.request_id!r}"
        out, n = self._abort(
            lambda r: r.cmd.sender == sender and target in ("", r.cmd.request_id),
            sender,
            why,
            now_ns,
        )
        if target and not n:
            return [self._reject(sender, cmd.request_id, f"no pending request {target!r}", now_ns)]
        out += self._forward(now_ns)
        out.append(self._reply(sender, cmd.request_id, "done", f"{n} moves cancelled", now_ns))
        return out

    def _control(self, cmd: RobotCommand, rank: int, kind: str, now_ns: int) -> list[Output]:
        req = self._new(cmd, rank)
        self._controls[req.robot_id] = req
        self.counters.accepted += 1
        self.counters.forwarded += 1
        fwd = RobotCommand(
            stamp_ns=now_ns, request_id=req.robot_id, sender=cmd.sender, kind=cmd.kind
        )
        return [self._reply_to(req, "accepted", "", now_ns), ("robot/command", fwd)]

    def _abort(
        self, which: Callable[[_Request], bool], sender: str, why: str, now_ns: int
    ) -> tuple[list[Output], int]:
        """Abort the running and queued moves ``which(request)`` selects; returns the
        outputs and how many were aborted."""
        out: list[Output] = []
        victims: list[_Request] = []
        active = self.active
        if active is not None and which(active):
            victims.append(active)
            self.active = None
            self._n += 1
            cancel = RobotCommand(
                stamp_ns=now_ns,
                request_id=f"{self._n}:abort",
                sender="event_handler",
                kind="cancel",
                target_id=active.robot_id,
            )
            out.append(("robot/command", cancel))
        for q in self.queues:
            keep = deque(r for r in q if not which(r))
            victims += [r for r in q if which(r)]
            q.clear()
            q.extend(keep)
        for r in victims:
            self._finish(r)
            own = r.cmd.sender == sender
            if own:
                self.counters.cancelled += 1
            else:
                self.counters.preempted += 1
            out.append(self._reply_to(r, "cancelled" if own else "preempted", why, now_ns))
        return out, len(victims)

    def _forward(self, now_ns: int) -> list[Output]:
        """Send the next move, highest class first, once the robot has none (and is
        not silent)."""
        out: list[Output] = []
        while self.active is None and not self.robot_silent:
            req = next((q.popleft() for q in self.queues if q), None)
            if req is None:
                break
            if req.base_T_tool is not None:
                try:
                    req.goal = self._solve(req.base_T_tool, self._reference())
                except KinematicsError as exc:
                    self._finish(req)
                    self.counters.rejected += 1
                    out.append(self._reply_to(req, "rejected", f"pose unreachable: {exc}", now_ns))
                    continue
            self.active = req
            self.counters.forwarded += 1
            c = req.cmd
            fwd = RobotCommand(
                stamp_ns=now_ns,
                request_id=req.robot_id,
                sender=c.sender,
                kind="move_joints",
                goal_rad=req.goal,
                speed_fraction=c.speed_fraction,
                tag=c.tag,
            )
            out.append(("robot/command", fwd))
        return out

    # --- bookkeeping ----------------------------------------------------------------
    def _new(self, cmd: RobotCommand, rank: int) -> _Request:
        self._n += 1
        return _Request(cmd=cmd, rank=rank, robot_id=f"{self._n}:{cmd.sender}/{cmd.request_id}")

    def _finish(self, req: _Request) -> None:
        self._pending.get(req.cmd.sender, set()).discard(req.cmd.request_id)

    def _reject(self, sender: str, request_id: str, reason: str, now_ns: int) -> Output:
        self.counters.rejected += 1
        return self._reply(sender, request_id, "rejected", reason, now_ns)

    def _reply_to(self, req: _Request, status: str, reason: str, now_ns: int) -> Output:
        return self._reply(req.cmd.sender, req.cmd.request_id, status, reason, now_ns)

    def _reply(self, sender: str, request_id: str, status: str, reason: str, now_ns: int) -> Output:
        res = CommandResult(
            stamp_ns=now_ns,
            request_id=request_id,
            sender=sender,
            status=status,  # type: ignore[arg-type]
            reason=reason,
        )
        return (f"commands/{sender}/result", res)

    # --- state ----------------------------------------------------------------------
    def queued(self) -> int:
        """Moves waiting (not counting the one at the robot)."""
        return sum(len(q) for q in self.queues)

    def status(self) -> tuple[str, str]:
        """A one-line summary for the heartbeat."""
        c = self.counters
        paused = ""
        if self.paused_by is not None:
            paused = f", paused by {self.settings.classes[self.paused_by]}"
        if self.robot_silent:
            paused += ", the software robot silent"
        return "degraded" if self.robot_silent else "ok", (
            f"{'moving' if self.active else 'idle'}{paused}, {self.queued()} queued; "
            f"{c.accepted} accepted, {c.rejected} rejected ({c.malformed} malformed), "
            f"{c.done} done, {c.preempted} preempted, {c.cancelled} cancelled"
        )
