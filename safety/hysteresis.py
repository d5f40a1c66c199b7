"""The override limiter: falls at once, rises only after the separation has cleared a
higher override by a margin for a hold time, and then at a bounded rate.

Without it an override computed from a noisy separation chatters around every
threshold (each step of a person's sway would jerk the robot). The limiter never
returns more than the current target, so it only ever makes the robot slower than the
freshest valid inputs allow.
"""

from __future__ import annotations

from safety.config import HysteresisConfig

__all__ = ["OverrideLimiter"]


class OverrideLimiter:
    """Shapes the target override into the published one.

    Args:
        config: Margin (applied by the caller as ``resume_target``), hold time and
            rise rate.
    """

    def __init__(self, config: HysteresisConfig) -> None:
        self.config = config
        self.value = 0.0
        self.stopped = True
        self._clear_since_ns: int | None = None
        self._last_ns: int | None = None

    def reset(self) -> None:
        """Back to a protective stop (as at start)."""
        self.value = 0.0
        self.stopped = True
        self._clear_since_ns = None

    def update(self, now_ns: int, target: float, resume_target: float, stop: bool) -> float:
        """The published override at ``now_ns``.

        Args:
            now_ns: Tick time, nanoseconds (non-decreasing between calls).
            target: Largest override the inputs allow now, in [0, 1].
            resume_target: Largest override the inputs allow with the resume margin
                taken off the separation (<= ``target``).
            stop: A protective stop is required now.

        Returns:
            The override in [0, ``target``]; ``self.stopped`` tells whether it is a stop.
        """
        dt_s = 0.0 if self._last_ns is None else max(0.0, (now_ns - self._last_ns) / 1e9)
        self._last_ns = now_ns
        if stop or not target > 0.0:
            self.value = 0.0
            self.stopped = self.stopped or stop
            self._clear_since_ns = None
            return self.value
        if target <= self.value:
            self.value = target  # lowering is always immediate
            self._clear_since_ns = None
            return self.value
        goal = min(target, resume_target)
        # never rising into the creeping band below min_override (the core stops there)
        if goal <= self.value or goal < self.config.min_override:
            self._clear_since_ns = None  # room to rise, but not with the margin
            return self.value
        if self._clear_since_ns is None:
            self._clear_since_ns = now_ns
        held_s = (now_ns - self._clear_since_ns) / 1e9
        if held_s >= self.config.resume_hold_s:
            # Rise from the first step after the hold (dt since the previous tick).
            step = self.config.max_rise_per_s * dt_s if held_s > 0.0 else 0.0
            self.value = min(goal, max(self.value + step, self.config.min_override))
            if self.value > 0.0:
                self.stopped = False
        return self.value
