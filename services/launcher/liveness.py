"""Which of the launcher's children are hung: a pure state machine over heartbeats.

A child process can live while its service is stuck (a thread blocked for ever, a
starved loop): its heartbeat (``health/<instance>``) stops and nothing exits. The
launcher feeds every heartbeat it receives to :meth:`Liveness.step` and asks
:meth:`Liveness.due` which children to stop; it restarts them by their policy. Time
comes from the arguments (any one clock, nanoseconds); there is no I/O.

The rules:

- A heartbeat belongs to a child only if both its instance name and its process id
  match: another process of the same name (a second launch) never keeps a hung
  child alive.
- A child silent for longer than the heartbeat timeout since its last heartbeat is
  due. Any status counts as a heartbeat (``starting`` and ``stopping`` too).
- Start-up can take long (compiling kernels on a cold machine): until a child has
  sent a heartbeat whose status is not ``starting``, its silence is judged by the
  start timeout instead (counted from its start while it has sent none).
- A silent child whose loop thread is working (its CPU time, fed by :meth:`Liveness.cpu`,
  grew by at least ``busy_fraction`` of the wall time over the last heartbeat
  timeout) is compiling a kernel on first use or starved by a loaded machine more
  likely than hung: it too gets the start timeout. A loop thread that is blocked (a
  deadlock, a call that never returns, a stopped process) uses no CPU and is due at
  the heartbeat timeout; one spinning for ever at the start timeout. Without CPU
  samples every child is judged as idle.
- Silence is only counted while the bus demonstrably works: a child is due only once
  heartbeats of others (any process's, the routers' included) have kept arriving,
  none more than half the heartbeat timeout after the one before, for longer than
  the limit since the child's last one. If the launcher's own session loses the bus,
  every heartbeat stops at once and nobody is killed for it; and after such a lull
  (or the launcher itself stalled) every child gets the whole limit again before the
  first heartbeat back can condemn it.
- A child is reported once; :meth:`Liveness.forget` it when its process has gone.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from bus.messages import Heartbeat

__all__ = ["Hung", "Liveness"]


@dataclass(frozen=True)
class Hung:
    """A child whose heartbeat stopped while the launcher still watches it.

    Attributes:
        instance: Its instance name.
        pid: Its process id.
        silent_s: Seconds since its last heartbeat (since its start if it sent none).
        reason: What the launcher logs, e.g. ``heartbeat lost for 5.2 s``.
    """

    instance: str
    pid: int
    silent_s: float
    reason: str


@dataclass
class _Watched:
    started_ns: int
    last_ns: int | None = None
    started: bool = False  # a heartbeat other than ``starting`` came
    reported: bool = False
    #: (sampled at ns, loop thread CPU seconds), oldest first.
    cpu: deque[tuple[int, float]] = field(default_factory=lambda: deque(maxlen=256))


class Liveness:
    """Heartbeat timeouts of the children one launcher runs.

    Args:
        heartbeat_timeout_s: Longest silence of a started child, seconds; 0 turns it off.
        start_timeout_s: Longest silence while a child has not reported anything but
            ``starting`` (or nothing at all), or while its loop thread is busy, seconds;
            0 turns it off.
        busy_fraction: A loop thread that used at least this share of one core over
            the last heartbeat timeout is busy.

    Raises:
        ValueError: A timeout is negative.
    """

    def __init__(
        self, heartbeat_timeout_s: float, start_timeout_s: float, busy_fraction: float = 0.02
    ) -> None:
        if heartbeat_timeout_s < 0 or start_timeout_s < 0:
            raise ValueError(
                f"timeouts must be >= 0 (0 = off), got heartbeat {heartbeat_timeout_s} s, "
                f"start {start_timeout_s} s"
            )
        self._timeout_ns = round(heartbeat_timeout_s * 1e9)
        self._start_timeout_ns = round(start_timeout_s * 1e9)
        self._busy_fraction = busy_fraction
        # A lull longer than this without any heartbeat means the bus (or this
        # launcher) was away, not the children.
        self._lull_ns = (self._timeout_ns or self._start_timeout_ns) // 2
        self._children: dict[tuple[str, int], _Watched] = {}
        self._heard_ns: int | None = None
        self._up_since_ns = 0

    def watch(self, instance: str, pid: int, started_ns: int) -> None:
        """Start watching the process ``pid`` of ``instance``, started at ``started_ns``."""
        self._children[(instance, pid)] = _Watched(started_ns)

    def forget(self, instance: str, pid: int) -> None:
        """Stop watching a process (it exited); unknown ones are ignored."""
        self._children.pop((instance, pid), None)

    def watched(self) -> list[tuple[str, int]]:
        """(instance, pid) of every watched process."""
        return list(self._children)

    def cpu(self, instance: str, pid: int, loop_cpu_s: float, at_ns: int) -> None:
        """Take a sample of a watched process's loop thread CPU time (seconds) at ``at_ns``."""
        child = self._children.get((instance, pid))
        if child is not None and (not child.cpu or at_ns > child.cpu[-1][0]):
            child.cpu.append((at_ns, loop_cpu_s))

    def _busy(self, child: _Watched, now_ns: int) -> bool:
        """Its loop thread worked over (about) the last heartbeat timeout."""
        window_start = now_ns - self._timeout_ns
        ref = None
        for sample in child.cpu:  # the last sample at or before the window's start
            if sample[0] > window_start:
                break
            ref = sample
        if ref is None:
            return False
        at_ns, cpu_s = child.cpu[-1]
        half_ns = self._timeout_ns // 2
        if now_ns - at_ns > half_ns or at_ns - ref[0] < half_ns:
            return False  # too few recent samples to tell
        return cpu_s - ref[1] >= self._busy_fraction * (at_ns - ref[0]) / 1e9

    def step(self, heartbeat: Heartbeat, received_ns: int) -> None:
        """Take one heartbeat received at ``received_ns`` (any process's)."""
        if self._heard_ns is None or received_ns - self._heard_ns > self._lull_ns:
            self._up_since_ns = received_ns
        if self._heard_ns is None or received_ns > self._heard_ns:
            self._heard_ns = received_ns
        child = self._children.get((heartbeat.service, heartbeat.pid))
        if child is None or received_ns < child.started_ns:
            return  # another process, or one before this child's start (a reused pid)
        if child.last_ns is None or received_ns > child.last_ns:
            child.last_ns = received_ns
        if heartbeat.status != "starting":
            child.started = True

    def due(self, now_ns: int) -> list[Hung]:
        """The watched children to stop now, each reported once."""
        out: list[Hung] = []
        if self._heard_ns is None:
            return out
        for (instance, pid), child in self._children.items():
            if child.reported:
                continue
            busy = False
            if not child.started:
                limit_ns = self._start_timeout_ns
            elif self._timeout_ns == 0:
                continue
            else:
                busy = self._busy(child, now_ns)
                limit_ns = self._start_timeout_ns if busy else self._timeout_ns
            if limit_ns == 0:
                continue
            since_ns = child.started_ns if child.last_ns is None else child.last_ns
            if self._heard_ns - max(since_ns, self._up_since_ns) <= limit_ns:
                continue
            child.reported = True
            silent_s = max(0, now_ns - since_ns) / 1e9
            if child.last_ns is None:
                reason = f"no heartbeat {silent_s:.1f} s after its start"
            elif not child.started:
                reason = f"heartbeat lost for {silent_s:.1f} s while starting"
            else:
                reason = f"heartbeat lost for {silent_s:.1f} s"
            if busy:
                reason += " (its loop thread busy)"
            out.append(Hung(instance, pid, silent_s, reason))
        return out
