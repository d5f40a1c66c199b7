"""Counting and rate-limited logging of payloads a subscriber rejected."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

__all__ = ["RejectCounter"]


class RejectCounter:
    """Counts rejected payloads per key; logs each key at most once per interval.

    Args:
        logger: Where the rejection lines go.
        log_interval_s: Minimum seconds between two log lines for one key.
        clock: Monotonic clock in seconds (injected for tests).
    """

    def __init__(
        self,
        logger: logging.Logger,
        log_interval_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._logger = logger
        self._interval = log_interval_s
        self._clock = clock
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}
        self._last_log: dict[str, float] = {}
        self._last_reason: dict[str, str] = {}
        self._suppressed: dict[str, int] = {}

    def reject(self, key: str, reason: str) -> None:
        """Count one rejected payload on ``key`` for ``reason``."""
        now = self._clock()
        with self._lock:
            self._counts[key] = self._counts.get(key, 0) + 1
            self._last_reason[key] = reason
            last = self._last_log.get(key)
            if last is not None and now - last < self._interval:
                self._suppressed[key] = self._suppressed.get(key, 0) + 1
                return
            self._last_log[key] = now
            suppressed = self._suppressed.pop(key, 0)
            total = self._counts[key]
        more = f" (+{suppressed} more since last report)" if suppressed else ""
        self._logger.warning(
            "rejected payload on %s: %s%s",
            key,
            reason,
            more,
            extra={"key": key, "reason": reason, "rejected_total": total},
        )

    def counts(self) -> dict[str, int]:
        """A snapshot of rejected payloads per key."""
        with self._lock:
            return dict(self._counts)

    def total(self) -> int:
        """All rejected payloads, over every key."""
        with self._lock:
            return sum(self._counts.values())

    def last_reason(self, key: str) -> str | None:
        """The reason the latest payload on ``key`` was rejected, if any was."""
        with self._lock:
            return self._last_reason.get(key)
