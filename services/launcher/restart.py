"""Restart decisions for supervised children: a pure state machine, no processes."""

from __future__ import annotations

from dataclasses import dataclass

from services.cellconfig import RestartPolicy

__all__ = ["RestartDecision", "RestartTracker"]


@dataclass(frozen=True)
class RestartDecision:
    """What to do about a child that exited.

    Attributes:
        restart: Start it again.
        delay_s: After this long.
        reason: Why (logged by the launcher).
    """

    restart: bool
    delay_s: float
    reason: str


class RestartTracker:
    """Exponential backoff per child, reset after a long enough run.

    Args:
        policy: The child's restart policy.
    """

    def __init__(self, policy: RestartPolicy) -> None:
        self.policy = policy
        self.restarts = 0
        self._next_delay = policy.backoff_initial_s

    def on_exit(self, exit_code: int, ran_for_s: float, hung: str | None = None) -> RestartDecision:
        """Decide after the child exited with ``exit_code`` having run ``ran_for_s`` seconds.

        ``exit_code`` is negative for a signal (as ``subprocess`` reports it). ``hung``
        says why the launcher stopped it (``heartbeat lost for 5.2 s``): that is a
        failure whatever the exit code (a hung service may still exit cleanly on
        SIGTERM).
        """
        p = self.policy
        how = f"exit code {exit_code}" if exit_code >= 0 else f"killed by signal {-exit_code}"
        if hung is not None:
            how = f"{hung}, stopped: {how}"
        if p.policy == "never":
            return RestartDecision(False, 0.0, f"{how}; restart policy is 'never'")
        if p.policy == "on-failure" and exit_code == 0 and hung is None:
            return RestartDecision(False, 0.0, "exited cleanly; restart policy is 'on-failure'")
        if exit_code == 2 and p.policy == "on-failure" and hung is None:
            # 2 is a configuration error: restarting cannot fix it.
            return RestartDecision(False, 0.0, f"{how} (configuration error); not restarting")
        if ran_for_s >= p.reset_after_s:
            self._next_delay = p.backoff_initial_s
        delay = self._next_delay
        self._next_delay = min(self._next_delay * p.backoff_factor, p.backoff_max_s)
        self.restarts += 1
        return RestartDecision(
            True, delay, f"{how} after {ran_for_s:.1f} s; restart {self.restarts} in {delay:.2f} s"
        )
