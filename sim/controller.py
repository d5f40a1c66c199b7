"""Simulated robot controller: point-to-point joint motion under a speed override,
protective stops with a braking model, and switchable servo/mechanics effects.

Motion is a synchronised trapezoidal profile in a path parameter, followed in
*trajectory time* ``tau`` whose rate is the applied speed scale ``s`` (time
scaling, as industrial scaled-trajectory controllers do): the path never
changes, only how fast it is travelled. ``s`` follows the commanded override at
a bounded rate, so accelerations stay bounded. A protective stop keeps the
current speed for the reaction time, then brings ``s`` to zero at the rate that
decelerates the fastest joint at its braking limit: the stopping distance is
``v t_r + v^2 / (2 a_brake)`` per joint, growing with speed.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Annotated

import msgspec
import numpy as np
from numpy.typing import NDArray

from sim.robot_effects import RobotEffects

__all__ = ["ControllerSettings", "ControllerState", "Move", "RobotController", "RobotEffects"]

Array = NDArray[np.float64]

#: Overrides kept within the freshness window at most; more (no supervisor sends that
#: many between two controller steps) is a flood, taken as a stop.
_MAX_WINDOW = 256


class ControllerSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Controller behaviour.

    Attributes:
        override_rate_per_s: Fastest change of the applied speed scale (1/s).
        reaction_s: Time from a protective stop request to braking.
        brake_decel_factor: Braking deceleration as a multiple of each joint's
            acceleration limit.
        require_override: Without a fresh override the robot does not move
            (fail closed): when the last one is older than ``override_timeout_s`` the
            controller makes a protective stop (``reaction_s``, then braking), and
            resumes under fresh ones. Off only for standalone simulations without a
            supervisor.
        override_timeout_s: An override older than this counts as missing. The
            controller applies the most restrictive of the overrides of this window,
            never simply the newest stamp: a forged faster one cannot lift a stop or
            a slower scale received within it.
        override_max_future_s: An override stamped further ahead of the controller's
            clock than this is refused and counted (a stamp an hour ahead would keep
            the watchdog fed for the hour).
    """

    override_rate_per_s: Annotated[float, msgspec.Meta(gt=0.0)] = 4.0
    reaction_s: Annotated[float, msgspec.Meta(ge=0.0)] = 0.05
    brake_decel_factor: Annotated[float, msgspec.Meta(gt=0.0)] = 1.5
    require_override: bool = True
    override_timeout_s: Annotated[float, msgspec.Meta(gt=0.0)] = 0.1
    override_max_future_s: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.01


@dataclass(frozen=True)
class Move:
    """A point-to-point joint move.

    Attributes:
        goal_rad: Target joints.
        speed_fraction: Fraction of the joint velocity limits to use (0, 1].
        tag: Free text carried to the state (e.g. ``pick part 2``).
        request_id: Id carried to the state (moves commanded over the bus).
    """

    goal_rad: Array
    speed_fraction: float = 1.0
    tag: str = ""
    request_id: str = ""


@dataclass
class ControllerState:
    """What the controller reports each step (true and measured)."""

    stamp_ns: int
    q_cmd: Array
    qd_cmd: Array
    q_motor: Array
    q_link: Array
    q_measured: Array
    speed_scale: float
    stopped: bool
    protective_stop: bool
    moving: bool
    tag: str
    request_id: str = ""
    done_id: str = ""
    paused: bool = False


@dataclass
class _Profile:
    start: Array
    delta: Array
    t_acc: float
    t_total: float
    v_peak: float  # path units per second of trajectory time
    a: float
    tag: str
    request_id: str = ""

    def at(self, tau: float) -> tuple[float, float]:
        """Path position and velocity (per trajectory second) at trajectory time tau."""
        tau = min(max(tau, 0.0), self.t_total)
        if tau < self.t_acc:
            return 0.5 * self.a * tau * tau, self.a * tau
        t_dec = self.t_total - self.t_acc
        if tau <= t_dec:
            return 0.5 * self.a * self.t_acc**2 + self.v_peak * (tau - self.t_acc), self.v_peak
        rem = self.t_total - tau
        return 1.0 - 0.5 * self.a * rem * rem, self.a * rem


def _profile(
    start: Array, goal: Array, vmax: Array, amax: Array, fraction: float, tag: str
) -> _Profile:
    delta = goal - start
    mag = np.abs(delta)
    if float(mag.max()) < 1e-12:
        return _Profile(start, delta, 0.0, 0.0, 0.0, 1.0, tag)
    with np.errstate(divide="ignore", over="ignore"):  # a joint that (nearly) stays
        v = float(np.min(np.where(mag > 0, vmax * fraction / mag, np.inf)))
        a = float(np.min(np.where(mag > 0, amax / mag, np.inf)))
    t_acc = v / a
    if a * t_acc * t_acc >= 1.0:  # triangle profile: never reaches v
        t_acc = math.sqrt(1.0 / a)
        v = a * t_acc
        return _Profile(start, delta, t_acc, 2 * t_acc, v, a, tag)
    t_total = 1.0 / v + t_acc
    return _Profile(start, delta, t_acc, t_total, v, a, tag)


@dataclass
class RobotController:
    """The controller core. Time comes from the caller (``step(now_ns)``).

    Args:
        q0: Initial joints, rad.
        vmax: Joint velocity limits, rad/s.
        amax: Joint acceleration limits, rad/s².
        settings: Behaviour.
        effects: Mechanical effects.
        gravity_torque: Callable q -> gravity torque (N·m) per joint, for sag.
    """

    q0: Array
    vmax: Array
    amax: Array
    settings: ControllerSettings = field(default_factory=ControllerSettings)
    effects: RobotEffects = field(default_factory=RobotEffects)
    gravity_torque: object = None

    def __post_init__(self) -> None:
        self.q_cmd = np.array(self.q0, dtype=float)
        n = len(self.q_cmd)
        self._lag_s = self.effects.per_joint("servo_lag_s", n)
        self._half_play = 0.5 * self.effects.per_joint("backlash_rad", n)
        self._compliance = self.effects.per_joint("gravity_compliance_rad_per_nm", n)
        self.qd_cmd = np.zeros_like(self.q_cmd)
        self.q_motor = self.q_cmd.copy()
        self._link = self.q_cmd.copy()  # link angles before gravity sag
        self._prev_cmd = self.q_cmd.copy()  # the command at the previous step (servo lag)
        self.queue: deque[Move] = deque()
        self.profile: _Profile | None = None
        self.tau = 0.0
        self.s = 0.0
        self.override = 1.0
        #: The overrides received within the freshness window: (stamp_ns, scale, stop).
        self._window: list[tuple[int, float, bool]] = []
        #: Overrides refused for a stamp ahead of the controller's clock.
        self.refused_ahead = 0
        self.stop_requested = False
        self._stop_since_ns: int | None = None
        #: Since when no fresh override has been there (the watchdog's stop), and how
        #: many such stops there were.
        self._lost_since_ns: int | None = None
        self.watchdog_stops = 0
        self._brake_rate = 0.0
        self.last_ns: int | None = None
        self.brake_decel = self.amax * self.settings.brake_decel_factor
        self.paused = False
        self._cancelling = False
        self.done_id = ""

    def speed_bound_rad_s(self, next_move: Move | None = None) -> Array | None:
        """The fastest each joint moves at override 1 over the move in progress and the
        next one (the first queued, else ``next_move``), rad/s: each joint's share of
        its profile's peak path speed. None when the next move is not known (idle
        with nothing queued: a command could start any move)."""
        upcoming = self.queue[0] if self.queue else next_move
        if self.profile is None and upcoming is None:
            return None
        bound = np.zeros_like(self.vmax)
        start = self.q_cmd
        if self.profile is not None:
            bound = np.abs(self.profile.delta) * self.profile.v_peak
            start = self.profile.start + self.profile.delta
        if upcoming is not None:
            nxt = _profile(start, np.asarray(upcoming.goal_rad, dtype=float), self.vmax,
                           self.amax, upcoming.speed_fraction, upcoming.tag)  # fmt: skip
            bound = np.maximum(bound, np.abs(nxt.delta) * nxt.v_peak)
        out: Array = np.minimum(bound, self.vmax)
        return out

    # --- inputs -----------------------------------------------------------------------
    def command(self, move: Move) -> None:
        """Queue a point-to-point move."""
        if not 0.0 < move.speed_fraction <= 1.0:
            raise ValueError(f"speed_fraction = {move.speed_fraction}, must be in (0, 1]")
        self.queue.append(move)

    def pause(self) -> None:
        """Hold on the path: slow to a halt within the limits, keep the move."""
        self.paused = True

    def resume(self) -> None:
        """Go on after :meth:`pause`."""
        self.paused = False

    def cancel(self) -> None:
        """Drop every queued move; slow the move in progress to a halt, then drop it.
        Moves commanded after this call run next, from where the arm stopped."""
        self.queue.clear()
        if self.profile is not None:
            self._cancelling = True

    def set_override(
        self, scale: float, stop: bool, stamp_ns: int, received_ns: int | None = None
    ) -> None:
        """Take a speed override (from the safety supervisor, or the software robot).

        A stop takes effect on arrival; ``stop=False`` clears it only once no stop of
        the freshness window remains. One stamped ahead of the controller's clock by
        more than ``override_max_future_s`` is refused and counted.

        Args:
            scale: Speed scale, clipped to [0, 1].
            stop: A protective stop.
            stamp_ns: Its stamp (the controller's clock).
            received_ns: When it arrived, same clock (default: the last step's time).
        """
        now = received_ns if received_ns is not None else self.last_ns
        if now is not None and stamp_ns > now + int(self.settings.override_max_future_s * 1e9):
            self.refused_ahead += 1
            return
        scale = min(max(scale, 0.0), 1.0)
        self.override = scale
        self._window.append((stamp_ns, 0.0 if stop else scale, stop))
        self._prune(now if now is not None else stamp_ns)
        if stop and not self.stop_requested:
            self.stop_requested = True
            self._stop_since_ns = stamp_ns
        elif not stop and not any(w[2] for w in self._window):
            self.stop_requested = False
            self._stop_since_ns = None

    def _prune(self, now_ns: int) -> None:
        """Forget the overrides older than the freshness window at ``now_ns``. Only
        :meth:`set_override` changes the window (a bus callback may call it while
        another thread steps, which only reads it)."""
        cutoff = now_ns - int(self.settings.override_timeout_s * 1e9)
        if any(w[0] < cutoff for w in self._window):
            self._window = [w for w in self._window if w[0] >= cutoff]
        if len(self._window) > _MAX_WINDOW:  # a flood between two steps: a stop
            newest = max(w[0] for w in self._window)
            self._window = [*self._window[-_MAX_WINDOW:], (newest, 0.0, True)]

    def protective_stop(self, stamp_ns: int) -> None:
        """Stop now (reaction delay, then braking); ``set_override(.., stop=False)`` clears it."""
        self.stop_requested = True
        self._stop_since_ns = stamp_ns

    # --- dynamics ---------------------------------------------------------------------
    def _fresh(self, now_ns: int) -> float | None:
        """The most restrictive fresh override's scale, None without one."""
        st = self.settings
        cutoff, ahead = (
            now_ns - int(st.override_timeout_s * 1e9),
            now_ns + int(st.override_max_future_s * 1e9),
        )
        fresh = [w[1] for w in list(self._window) if cutoff <= w[0] <= ahead]
        return min(fresh) if fresh else None

    def _target_scale(self, fresh: float | None) -> float:
        """The scale to ramp to, from the most restrictive fresh override's scale
        ``fresh`` (:meth:`_fresh`; 0 without one, if required)."""
        if self.paused or self._cancelling:
            return 0.0
        if fresh is not None:
            return fresh
        return 0.0 if self.settings.require_override else self.override

    def braking_distance(self, qd: Array) -> Array:
        """The braking model's stopping distance per joint from joint speeds ``qd``, rad."""
        v = np.abs(qd)
        return v * self.settings.reaction_s + v * v / (2 * self.brake_decel)

    def step(self, now_ns: int) -> ControllerState:
        """Advance to ``now_ns`` and report the state."""
        dt = 0.0 if self.last_ns is None else max(0.0, (now_ns - self.last_ns) / 1e9)
        self.last_ns = now_ns
        if self._cancelling and (self.profile is None or self.s <= 0.0):
            self.profile = None
            self._cancelling = False
        if self.profile is None and self.queue:
            mv = self.queue.popleft()
            self.profile = _profile(
                self.q_cmd.copy(),
                np.asarray(mv.goal_rad, dtype=float),
                self.vmax,
                self.amax,
                mv.speed_fraction,
                mv.tag,
            )
            self.profile.request_id = mv.request_id
            self.tau = 0.0
        # The watchdog: with overrides required and none fresh, the controller makes a
        # protective stop of its own (reaction, then braking), not a ramp of the speed
        # scale: the supervisor's S_p counts on the robot braking once its override
        # expires (docs/safety.md, T_r). Fresh overrides lift it.
        fresh = self._fresh(now_ns)
        lost = (
            self.settings.require_override
            and not self.paused
            and not self._cancelling
            and fresh is None
        )
        if lost and self._lost_since_ns is None:
            self._lost_since_ns = now_ns
            self.watchdog_stops += self.s > 0.0
        elif not lost:
            self._lost_since_ns = None
        stopping = self.stop_requested or lost
        since_ns = self._stop_since_ns if self.stop_requested else self._lost_since_ns
        if stopping and since_ns is not None:
            if (now_ns - since_ns) / 1e9 >= self.settings.reaction_s:
                if self._brake_rate == 0.0:
                    self._brake_rate = self._braking_rate()
                self.s = max(0.0, self.s - self._brake_rate * dt)
            # within the reaction time the scale is held
        else:
            self._brake_rate = 0.0
            target = self._target_scale(fresh)
            up, down = self._scale_rates()
            self.s += min(max(target - self.s, -down * dt), up * dt)
        if self.profile is not None:
            self.tau += self.s * dt
            sigma, dsigma = self.profile.at(self.tau)
            self.q_cmd = self.profile.start + sigma * self.profile.delta
            self.qd_cmd = self.profile.delta * dsigma * self.s
            tag, request_id = self.profile.tag, self.profile.request_id
            if self.tau >= self.profile.t_total:
                self.q_cmd = self.profile.start + self.profile.delta
                self.qd_cmd = np.zeros_like(self.q_cmd)
                self.profile = None
                if not self._cancelling:
                    self.done_id = request_id
                self._cancelling = False
        else:
            self.qd_cmd = np.zeros_like(self.q_cmd)
            tag, request_id = "", ""
        self._apply_effects(dt)
        return self._state(now_ns, tag, request_id)

    def _scale_rates(self) -> tuple[float, float]:
        """Fastest rise and fall of ``s`` (1/s) that keep joint accelerations within the
        acceleration limits (rise) and the braking limits (fall): the joint acceleration
        is ``delta (sigma'' s^2 + sigma' s')``."""
        rate = self.settings.override_rate_per_s
        p = self.profile
        if p is None:
            return rate, rate
        _, dsigma = p.at(self.tau)
        if dsigma <= 1e-9:
            return rate, rate
        mag = np.abs(p.delta)
        with np.errstate(divide="ignore", over="ignore"):
            a_path = float(np.min(np.where(mag > 0, self.amax / mag, np.inf)))
            b_path = float(np.min(np.where(mag > 0, self.brake_decel / mag, np.inf)))
        nominal = p.a if self.tau < p.t_acc or self.tau > p.t_total - p.t_acc else 0.0
        used = nominal * self.s * self.s
        up = max(0.0, a_path - used) / dsigma
        down = max(0.0, b_path - used) / dsigma
        return min(rate, up), min(rate, max(down, 1e-3))

    def _braking_rate(self) -> float:
        """ds/dt that decelerates the fastest joint (relative to its limit) at its limit."""
        if self.profile is None or self.s <= 0.0:
            return 1e9
        _, dsigma = self.profile.at(self.tau)
        joint_rate = np.abs(self.profile.delta) * dsigma  # rad/s per unit scale
        with np.errstate(divide="ignore", invalid="ignore"):
            need = np.where(joint_rate > 0, joint_rate / self.brake_decel, 0.0)
        worst = float(need.max())
        return 1e9 if worst <= 0 else 1.0 / worst

    def _apply_effects(self, dt: float) -> None:
        lag = self._lag_s
        if dt > 0.0 and lag.any():
            # Exact for a command linear over the step (a plain Euler-like update
            # would lag a ramp by servo_lag_s - dt/2 instead of servo_lag_s); a joint
            # without lag follows its command.
            tau = np.where(lag > 0.0, lag, 1.0)
            a = np.where(lag > 0.0, np.exp(-dt / tau), 0.0)
            ramp = np.where(lag > 0.0, 1.0 - tau * (1.0 - a) / dt, 1.0)
            self.q_motor = (
                a * self.q_motor + (1.0 - a) * self._prev_cmd + ramp * (self.q_cmd - self._prev_cmd)
            )
        else:
            self.q_motor = self.q_cmd.copy()
        self._prev_cmd = self.q_cmd.copy()
        half = self._half_play
        if half.any():
            # Play: the link stays put until the motor, crossing the dead band on a
            # reversal, pushes it from the other side.
            link = np.clip(self._link, self.q_motor - half, self.q_motor + half)
        else:
            link = self.q_motor.copy()
        self._link = link

    def link_angles(self) -> Array:
        """True link angles: motor angles through the backlash play, plus gravity sag."""
        q: Array = self._link.copy()
        if self._compliance.any() and callable(self.gravity_torque):
            tau = np.asarray(self.gravity_torque(q), dtype=float)
            sag = np.zeros_like(q)
            idx = [j - 1 for j in self.effects.gravity_sag_joints if 0 < j <= len(q)]
            sag[idx] = -self._compliance[idx] * tau[idx]
            q = q + sag
        return q

    def measured(self) -> Array:
        """What the encoders report (motor side, quantised)."""
        res = self.effects.encoder_resolution_rad
        q: Array = np.round(self.q_motor / res) * res if res > 0 else self.q_motor.copy()
        offset = self.effects.joint_offset_rad
        if offset:
            q = q + np.asarray(offset, dtype=float)[: len(q)]
        return q

    def _state(self, now_ns: int, tag: str, request_id: str = "") -> ControllerState:
        moving = self.profile is not None and self.s > 0.0
        return ControllerState(
            stamp_ns=now_ns,
            q_cmd=self.q_cmd.copy(),
            qd_cmd=self.qd_cmd.copy(),
            q_motor=self.q_motor.copy(),
            q_link=self.link_angles(),
            q_measured=self.measured(),
            speed_scale=self.s,
            stopped=not moving,
            protective_stop=self.stop_requested,
            moving=moving,
            tag=tag,
            request_id=request_id,
            done_id=self.done_id,
            paused=self.paused,
        )

    @property
    def idle(self) -> bool:
        """No move in progress or queued."""
        return self.profile is None and not self.queue
