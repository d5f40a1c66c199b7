"""The software robot's core: validated commands in, driver calls and results out.

It executes ``robot/command`` (from the event handler, already prioritised) in
the order received: one move at a time on the driver, the next when the driver
reports the previous one reached its goal. It applies the most restrictive of the
speed overrides it received whose stamps lie within the freshness window
(``override_deadline_s`` back from now): a stop takes effect the moment it
arrives, even stamped before one it holds, and no override, forged or delayed,
can lift a restriction another fresh one asks for; one stamped further ahead than
``max_future_s`` is refused and counted (a clock ahead of ours would never go
stale). With no fresh override it commands a protective stop through the driver
at every tick. Time comes from the caller; nothing here
reads a clock.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Annotated, Any

import msgspec
import numpy as np

from bus.messages import CommandResult, MotionBound, RobotCommand, SpeedOverride
from kinematics.robot_config import RobotConfig
from services.robot.driver import DriverMove, RobotDriver
from services.robot.drivers import UnknownDriverError, known_drivers

__all__ = ["RobotCore", "RobotSettings"]


class RobotSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<name>]`` of kind ``robot``.

    Attributes:
        robot: Robot description file (relative to the cell config).
        driver: The robot driver, by its registered name (``hricell.drivers`` entry
            points; built in: ``sim_bus``, the simulator's controller over the bus).
        driver_settings: The driver's own settings (what they are is the driver's).
        override_stream: Where the speed override comes from.
        require_override: Without a fresh override the robot is held in a protective
            stop (fail closed). ``false`` only for cells without a supervisor: the
            robot then runs at full speed until the first override arrives, and
            from then on overrides are required.
        override_deadline_s: An override older than this (by its stamp) is missing.
        max_future_s: An override stamped further ahead than this is refused.
        rate_hz: The watchdog and override cycle.
        feedback_deadline_s: Driver feedback older than this makes the service degraded.
        driver_watchdog_s: The simulated controller's own override timeout (``sim_bus``).
        max_speed_fraction: Moves are capped at this fraction of the joint speed limits;
            it must not exceed the safety config's ``max_program_speed_fraction``.
    """

    robot: str = "robots/lrmate200ib_opw.toml"
    driver: str = "sim_bus"
    driver_settings: dict[str, Any] = msgspec.field(default_factory=dict)
    override_stream: str = "safety/speed_override"
    require_override: bool = True
    override_deadline_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.1
    max_future_s: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.01
    rate_hz: Annotated[float, msgspec.Meta(ge=20.0, le=1000.0)] = 100.0
    feedback_deadline_s: Annotated[float, msgspec.Meta(gt=0.0)] = 0.5
    driver_watchdog_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.1
    max_speed_fraction: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 1.0

    def __post_init__(self) -> None:
        if self.driver not in known_drivers():
            raise UnknownDriverError(self.driver, known_drivers())


#: Fresh overrides the window holds at most: a supervisor at 1 kHz sends 100 within the
#: default 0.1 s deadline; more is a flood, and the robot stops while it lasts.
MAX_WINDOW = 256


class RobotCore:
    """The software robot.

    Args:
        settings: Its settings.
        robot: The robot description (joint count and limits).
        driver: The controller it drives.
    """

    def __init__(self, settings: RobotSettings, robot: RobotConfig, driver: RobotDriver) -> None:
        self.settings = settings
        self.driver = driver
        self.dof = robot.dof
        self.lower = robot.lower()
        self.upper = robot.upper()
        self.queue: deque[RobotCommand] = deque()
        self.current: RobotCommand | None = None
        self.current_move_id = ""
        self.paused = False
        #: The fresh overrides received: (stamp_ns, scale, stop), pruned by age.
        self.window: list[tuple[int, float, bool]] = []
        self.override_required = settings.require_override
        self._had_override = False
        self.stopped_for = ""  # why the last tick stopped the robot ("" = it did not)
        self.refused_overrides = 0
        #: Stops that arrived older than the deadline (each held one deadline from then).
        self.late_stops = 0
        self.done = 0
        self._moves = 0
        self._cleared = False
        self.joint_names = tuple(j.name for j in robot.joints)
        self.vmax = robot.velocity_limits()
        #: Where the move in progress started (None if the driver had no joints yet:
        #: no bound is published then, and the supervisor takes the limits).
        self._current_start: tuple[float, ...] | None = None
        #: Request id -> stamp of the first published motion bound that covered it.
        self._announced: dict[str, int] = {}
        #: The newest override's ``motion_bound_stamp_ns`` (-1: none received yet).
        self._override_bound_ns: int | None = -1
        self._override_stamp_ns = -1
        #: Dispatch attempts a move waited at for an override that knew of it.
        self.held_for_bound = 0

    def _clear_driver_once(self) -> None:
        """Before anything else, drop whatever a previous instance left on the driver: a
        restarted software robot must not let a move it knows nothing of go on."""
        if not self._cleared:
            self._cleared = True
            self.driver.cancel()

    # --- commands -------------------------------------------------------------------
    def on_command(self, cmd: RobotCommand, now_ns: int) -> list[CommandResult]:
        """Take one command; returns the results to publish."""
        out: list[CommandResult] = []
        if cmd.kind == "move_joints":
            reason = self._check_move(cmd)
            if reason:
                return [self._result(cmd, "rejected", reason, now_ns)]
            self.queue.append(cmd)
            out.append(self._result(cmd, "accepted", "", now_ns))
        elif cmd.kind == "move_pose":
            return [
                self._result(
                    cmd,
                    "rejected",
                    "the software robot takes joint goals; send poses to the event handler",
                    now_ns,
                )
            ]
        elif cmd.kind == "pause":
            self.paused = True
            self.driver.pause()
            out.append(self._result(cmd, "done", "", now_ns))
        elif cmd.kind == "resume":
            self.paused = False
            self.driver.resume()
            out.append(self._result(cmd, "done", "", now_ns))
        elif cmd.kind in ("cancel", "stop"):
            target = cmd.target_id if cmd.kind == "cancel" else ""
            aborted = self._abort(target, f"{cmd.kind} {cmd.request_id}", now_ns)
            if target and not aborted:
                return [self._result(cmd, "rejected", f"no request {target!r} here", now_ns)]
            out += aborted
            out.append(self._result(cmd, "done", "", now_ns))
        out += self._dispatch(now_ns)
        return out

    def _check_move(self, cmd: RobotCommand) -> str:
        goal = cmd.goal_rad
        if len(goal) != self.dof:
            return f"goal_rad has {len(goal)} values, the robot has {self.dof} joints"
        if not all(math.isfinite(v) for v in goal):
            return "goal_rad is not finite"
        q = np.asarray(goal)
        bad = np.flatnonzero((q < self.lower) | (q > self.upper))
        if bad.size:
            i = int(bad[0])
            return (
                f"joint {i + 1} goal {q[i]:.4f} rad outside its limits "
                f"[{self.lower[i]:.4f}, {self.upper[i]:.4f}]"
            )
        if not (math.isfinite(cmd.speed_fraction) and 0.0 < cmd.speed_fraction <= 1.0):
            return f"speed_fraction = {cmd.speed_fraction}, must be in (0, 1]"
        return ""

    def _abort(self, target: str, why: str, now_ns: int) -> list[CommandResult]:
        out = []
        if self.current is not None and target in ("", self.current.request_id):
            self.driver.cancel()
            out.append(self._result(self.current, "cancelled", why, now_ns))
            self.current = None
            self.current_move_id = ""
        keep: deque[RobotCommand] = deque()
        for c in self.queue:
            if target in ("", c.request_id):
                out.append(self._result(c, "cancelled", why, now_ns))
            else:
                keep.append(c)
        self.queue = keep
        return out

    def _dispatch(self, now_ns: int) -> list[CommandResult]:
        """Send the next move once the driver has finished the previous one, and once
        the speed override in force was decided knowing of it (below)."""
        if self.current is not None or not self.queue or not self._known_to_override():
            return []
        self._clear_driver_once()
        fb = self.driver.feedback()
        self._current_start = fb.position_rad if fb is not None and fb.position_rad else None
        cmd = self.queue.popleft()
        self._moves += 1
        self.current = cmd
        self.current_move_id = f"{self._moves}:{cmd.request_id}"
        # Programs never move faster than the safety supervisor assumes they can.
        speed = min(cmd.speed_fraction, self.settings.max_speed_fraction)
        self.driver.send_move(DriverMove(self.current_move_id, cmd.goal_rad, speed, cmd.tag))
        return []

    def poll(self, now_ns: int) -> list[CommandResult]:
        """Check the driver's feedback: a finished move is done, the next one starts."""
        fb = self.driver.feedback()
        if self.current is None or fb is None or fb.done_id != self.current_move_id:
            return self._dispatch(now_ns)
        done = self.current
        self.current = None
        self.current_move_id = ""
        self.done += 1
        return [self._result(done, "done", "", now_ns), *self._dispatch(now_ns)]

    def _known_to_override(self) -> bool:
        """Whether the next move may start under the newest override: that override
        assumed every joint at its limit (no planned motion: it covers any move), or
        it used a motion bound published after the move was first announced in one.
        Without it a move could start at a speed the supervisor did not allow for.
        A cell without a supervisor (no override required) does not wait."""
        if not self.override_required or self._override_bound_ns is None:
            return True
        if self._override_bound_ns < 0:
            return True  # no override yet: the watchdog holds the robot anyway
        first = self._announced.get(self.queue[0].request_id)
        if first is not None and self._override_bound_ns >= first:
            return True
        self.held_for_bound += 1
        return False

    def motion_bound(self, now_ns: int) -> MotionBound | None:
        """The planned motion at ``now_ns`` (``robot/motion_bound``): per joint the
        fastest speed at override 1 over the move in progress and the next queued
        one (:meth:`RobotDriver.move_speed_bound`); None when idle with nothing
        queued, or when the move in progress's start is unknown."""
        if self.current is None and not self.queue:
            return None
        bound = np.zeros(self.dof)
        ids: list[str] = []
        start: tuple[float, ...] | None
        if self.current is not None:
            if self._current_start is None:
                return None
            bound = np.maximum(bound, self._move_bound(self._current_start, self.current))
            ids.append(self.current_move_id)
            start = self.current.goal_rad
        else:
            fb = self.driver.feedback()
            start = fb.position_rad if fb is not None and fb.position_rad else None
            if start is None:
                return None
        if self.queue:
            nxt = self.queue[0]
            bound = np.maximum(bound, self._move_bound(start, nxt))
            ids.append(nxt.request_id)
            self._announced.setdefault(nxt.request_id, now_ns)
        live = {c.request_id for c in self.queue}
        self._announced = {k: v for k, v in self._announced.items() if k in live}
        return MotionBound(
            stamp_ns=now_ns,
            names=self.joint_names,
            velocity_bound_rad_s=tuple(float(v) for v in np.minimum(bound, self.vmax)),
            move_ids=tuple(ids),
        )

    def _move_bound(self, start: tuple[float, ...], cmd: RobotCommand) -> np.ndarray:
        speed = min(cmd.speed_fraction, self.settings.max_speed_fraction)
        return self.driver.move_speed_bound(
            np.asarray(start, dtype=float), np.asarray(cmd.goal_rad, dtype=float), speed, self.vmax
        )

    # --- the speed override ---------------------------------------------------------
    def on_override(self, msg: SpeedOverride, now_ns: int) -> None:
        """Take an override received at ``now_ns`` and apply the window's through the driver."""
        if msg.stamp_ns > now_ns + int(self.settings.max_future_s * 1e9):
            self.refused_overrides += 1  # a clock ahead of ours could never go stale
            return
        self.override_required = True
        self._had_override = True
        if msg.stamp_ns >= self._override_stamp_ns:
            self._override_stamp_ns = msg.stamp_ns
            self._override_bound_ns = msg.motion_bound_stamp_ns
        stamp_ns = msg.stamp_ns
        if now_ns - stamp_ns > int(self.settings.override_deadline_s * 1e9):
            if not msg.stop:
                return  # stale on arrival: it restricts nothing any more
            # A stop takes effect on arrival however late: held one deadline from now.
            self.late_stops += 1
            stamp_ns = now_ns
        self.window.append((stamp_ns, 0.0 if msg.stop else msg.scale, msg.stop))
        held = self.held(now_ns)
        if held is not None:
            self.stopped_for = ""
            self.driver.set_speed_override(*held)

    def held(self, now_ns: int) -> tuple[float, bool, int] | None:
        """The override to apply at ``now_ns``: (scale, stop, stamp_ns) of the most
        restrictive fresh one (its scale and stop, the newest stamp); None if none is
        fresh. More than :data:`MAX_WINDOW` fresh overrides (no supervisor sends that
        many) is a flood: a stop."""
        cutoff = now_ns - int(self.settings.override_deadline_s * 1e9)
        self.window = [w for w in self.window if w[0] >= cutoff]
        if not self.window:
            return None
        newest = max(w[0] for w in self.window)
        if len(self.window) > MAX_WINDOW:
            self.window = self.window[-MAX_WINDOW:]
            return 0.0, True, newest
        return min(w[1] for w in self.window), any(w[2] for w in self.window), newest

    def expires_ns(self) -> int | None:
        """When the newest fresh override goes stale (the robot stops then), if any."""
        if not self.window:
            return None
        return max(w[0] for w in self.window) + int(self.settings.override_deadline_s * 1e9)

    def tick(self, now_ns: int) -> list[CommandResult]:
        """The fixed-rate cycle: feed the driver's watchdog or stop, and poll."""
        self._clear_driver_once()
        held = self.held(now_ns)
        if held is not None:
            self.stopped_for = ""
            self.driver.set_speed_override(*held)
        elif not self.override_required:
            self.stopped_for = ""
            self.driver.set_speed_override(1.0, False, now_ns)
        else:
            self.stopped_for = (
                "speed override stale" if self._had_override else "no speed override yet"
            )
            self.driver.protective_stop(now_ns)
        return self.poll(now_ns)

    # --- reporting ------------------------------------------------------------------
    def _result(self, cmd: RobotCommand, status: str, reason: str, now_ns: int) -> CommandResult:
        return CommandResult(
            stamp_ns=now_ns,
            request_id=cmd.request_id,
            sender=cmd.sender,
            status=status,  # type: ignore[arg-type]
            reason=reason,
        )

    def status(self, now_ns: int) -> tuple[str, str]:
        """``ok``, or ``degraded`` with why (override missing, no driver feedback)."""
        faults = []
        if self.stopped_for:
            faults.append(f"protective stop: {self.stopped_for}")
        fb = self.driver.feedback()
        if fb is None:
            faults.append("no driver feedback")
        elif (now_ns - fb.stamp_ns) / 1e9 > self.settings.feedback_deadline_s:
            faults.append(f"driver feedback {(now_ns - fb.stamp_ns) / 1e9:.1f} s old")
        if faults:
            return "degraded", "; ".join(faults)
        state = "paused" if self.paused else ("moving" if self.current else "idle")
        return "ok", f"{state}, {len(self.queue)} queued, {self.done} done"
