"""The pure part of ``hricell command``: the command from its arguments, and what the
results that come back mean (no I/O: the CLI moves the bytes).

A command goes to ``commands/<sender>``; the event handler answers on
``commands/<sender>/result`` with ``accepted`` or ``rejected``, and for a move later
with one of ``done``, ``preempted`` or ``cancelled`` (docs/robot-interface.md). The
sender's class (``safety``, ``operator``, ``program``) is what the event handler's
``senders`` table maps it to: that sets its priority.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from bus.errors import HricellError
from bus.messages import CommandResult, RobotCommand

__all__ = ["EXIT", "CommandArgsError", "ResultWatch", "build_command"]

#: Exit codes: the command did what was asked; the event handler or the robot refused
#: or aborted it; the arguments or the bus were wrong; no answer came in time.
EXIT = {"ok": 0, "refused": 1, "error": 2, "timeout": 3}


class CommandArgsError(HricellError):
    """A command's arguments are wrong.

    Args:
        option: The option (``--joints``).
        problem: What is wrong, with the value and what is allowed.
    """

    def __init__(self, option: str, problem: str) -> None:
        self.option = option
        self.problem = problem
        super().__init__(f"{option}: {problem}")


def _numbers(option: str, text: str, counts: tuple[int, ...]) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.replace(",", " ").split())
    except ValueError:
        raise CommandArgsError(option, f"{text!r} is not a list of numbers") from None
    if len(values) not in counts:
        want = " or ".join(str(c) for c in counts)
        raise CommandArgsError(option, f"{len(values)} numbers ({text!r}), expected {want}")
    if not all(math.isfinite(v) for v in values):
        raise CommandArgsError(option, f"{text!r} has a value that is not finite")
    return values


def build_command(
    kind: str,
    sender: str,
    request_id: str,
    stamp_ns: int,
    joints: str | None = None,
    pose: str | None = None,
    speed_fraction: float = 0.2,
    tag: str = "",
    target_id: str = "",
) -> RobotCommand:
    """The :class:`RobotCommand` of the CLI's arguments.

    Args:
        kind: ``move``, ``pause``, ``resume``, ``stop`` or ``cancel``.
        sender: The ``<sender>`` of ``commands/<sender>`` (its class is the priority).
        request_id: The request's id (results quote it).
        stamp_ns: Its stamp.
        joints: ``move`` to joint angles: one per joint, radians, comma-separated.
        pose: ``move`` to a tool pose in the base frame: ``x,y,z`` (m) and optionally
            ``qx,qy,qz,qw`` (default: tool pointing down, ``0,1,0,0``).
        speed_fraction: Fraction of the joint speed limits, (0, 1].
        tag: Carried to the robot's status.
        target_id: ``cancel``: the request it aborts ("" = all of the sender's).

    Raises:
        CommandArgsError: The arguments do not make a command (which option, why).
    """
    if kind == "move":
        if (joints is None) == (pose is None):
            raise CommandArgsError("move", "give exactly one of --joints and --pose")
        if not 0.0 < speed_fraction <= 1.0:
            raise CommandArgsError("--speed", f"{speed_fraction} is outside (0, 1]")
        if joints is not None:
            goal = _numbers("--joints", joints, tuple(range(1, 13)))
            return RobotCommand(
                stamp_ns=stamp_ns, frame_id="base", request_id=request_id, sender=sender,
                kind="move_joints", goal_rad=goal, speed_fraction=speed_fraction, tag=tag,
            )  # fmt: skip
        values = _numbers("--pose", pose or "", (3, 7))
        x, y, z = values[:3]
        qx, qy, qz, qw = values[3:] if len(values) == 7 else (0.0, 1.0, 0.0, 0.0)
        return RobotCommand(
            stamp_ns=stamp_ns, frame_id="base", request_id=request_id, sender=sender,
            kind="move_pose", position_m=(x, y, z), quaternion_xyzw=(qx, qy, qz, qw),
            speed_fraction=speed_fraction, tag=tag,
        )  # fmt: skip
    if joints is not None or pose is not None:
        raise CommandArgsError(kind, "--joints and --pose are for move only")
    if kind not in ("pause", "resume", "stop", "cancel"):
        raise CommandArgsError("command", f"{kind!r}: one of move, pause, resume, stop, cancel")
    return RobotCommand(
        stamp_ns=stamp_ns, frame_id="", request_id=request_id, sender=sender,
        kind=kind,  # type: ignore[arg-type]
        target_id=target_id,
    )  # fmt: skip


@dataclass
class ResultWatch:
    """Follows the results of one request until it is answered as asked.

    Args:
        request_id: The request.
        wait: Wait for its end (a move's ``done``, a control's ``done``), not only
            for ``accepted``.

    Attributes:
        seen: Every result of the request, in order.
    """

    request_id: str
    wait: bool
    seen: list[CommandResult] = field(default_factory=list)

    def step(self, result: CommandResult) -> int | None:
        """Take one result from ``commands/<sender>/result``; the exit code once the
        request is answered (:data:`EXIT`), else None (another's results are ignored)."""
        if result.request_id != self.request_id:
            return None
        self.seen.append(result)
        if result.status in ("rejected", "preempted", "cancelled"):
            return EXIT["refused"]
        if result.status == "done" or (result.status == "accepted" and not self.wait):
            return EXIT["ok"]
        return None
