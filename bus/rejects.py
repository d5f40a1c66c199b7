"""Counting and rate-limited logging of payloads a subscriber rejected."""

from __future__ import annotations

import logging
import re
import threading
import time
from collections.abc import Callable

__all__ = [
    "MAX_KEYS",
    "MAX_KEY_CHARS",
    "MAX_REASON_CHARS",
    "OTHER_KEYS",
    "REASON_CLASSES",
    "RejectCounter",
    "reason_class",
]

#: Keys counted one by one. Keys are the sender's to choose (a subscription to
#: ``health/*`` takes ``health/<anything>``), and every heartbeat carries the counts:
#: unbounded, bad payloads on many long keys would make a heartbeat over the 1 MiB a
#: receiver allows one, and the launcher stops a service whose heartbeats it no longer
#: receives. Rejections on further keys are counted together.
MAX_KEYS = 128
#: Rejections on keys not counted one by one (past :data:`MAX_KEYS`).
OTHER_KEYS = "(other keys)"
#: A longer key is counted (and logged) under its first this many characters.
MAX_KEY_CHARS = 200
#: A longer reason (one that quotes a key, or a 10,000-character sender name) is kept
#: and logged cut to this many characters.
MAX_REASON_CHARS = 500

#: Classes of rejection reasons, in the order they are tried; ``invalid value`` is
#: the rest (a message's own consistency checks, a service's checks of its input).
REASON_CLASSES: tuple[tuple[str, re.Pattern[str]], ...] = tuple(
    (name, re.compile(rx))
    for name, rx in (
        ("wrong schema", r"^schema '|expected 'hricell\.|expected 'foxglove\."),
        ("truncated", r"Input data was truncated"),
        ("malformed JSON", r"JSON is malformed|invalid utf-8|Invalid base64"),
        ("wrong version", r"at `\$\.schema_version`"),
        ("missing field", r"missing required field"),
        ("not finite", r"Number out of range|is not finite|non-finite"),
        ("wrong length", r"of length \d|entries, expected|length \d+ (?:but|expected)|names but"),
        ("wrong type", r"Expected `\w+`, got `\w+`"),
        ("out of range", r"Expected `\w+` [<>]=? |Invalid enum value|[Ii]nteger .*out of range"),
        ("invalid value", r""),
    )
)


def reason_class(reason: str) -> str:
    """The class of a rejection reason (one of :data:`REASON_CLASSES`' names)."""
    for name, rx in REASON_CLASSES:
        if rx.search(reason):
            return name
    return "invalid value"


class RejectCounter:
    """Counts rejected payloads per key and reason class; logs each key at most once per
    interval.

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
        self._by_reason: dict[str, dict[str, int]] = {}
        self._last_log: dict[str, float] = {}
        self._last_reason: dict[str, str] = {}
        self._suppressed: dict[str, int] = {}

    def reject(self, key: str, reason: str) -> None:
        """Count one rejected payload on ``key`` for ``reason`` (which must say what is
        wrong: an empty reason is counted as ``no reason given``).

        A key longer than :data:`MAX_KEY_CHARS` is counted under its beginning, and
        keys past the first :data:`MAX_KEYS` under :data:`OTHER_KEYS`."""
        reason = reason or "no reason given"
        cls = reason_class(reason)
        if len(reason) > MAX_REASON_CHARS:
            reason = f"{reason[:MAX_REASON_CHARS]}... ({len(reason)} characters)"
        now = self._clock()
        key = _shortened(key)
        with self._lock:
            if key not in self._counts and len(self._counts) >= MAX_KEYS:
                key = OTHER_KEYS
            self._counts[key] = self._counts.get(key, 0) + 1
            per = self._by_reason.setdefault(key, {})
            per[cls] = per.get(cls, 0) + 1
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
            extra={"key": key, "reason": reason, "reason_class": cls, "rejected_total": total},
        )

    def counts(self) -> dict[str, int]:
        """A snapshot of rejected payloads per key."""
        with self._lock:
            return dict(self._counts)

    def by_reason(self) -> dict[str, dict[str, int]]:
        """A snapshot of rejected payloads per key and reason class."""
        with self._lock:
            return {k: dict(v) for k, v in self._by_reason.items()}

    def total(self) -> int:
        """All rejected payloads, over every key."""
        with self._lock:
            return sum(self._counts.values())

    def last_reason(self, key: str) -> str | None:
        """The reason the latest payload on ``key`` was rejected, if any was."""
        with self._lock:
            return self._last_reason.get(_shortened(key))


def _shortened(key: str) -> str:
    """``key``, or its first :data:`MAX_KEY_CHARS` characters and its length."""
    if len(key) <= MAX_KEY_CHARS:
        return key
    return f"{key[:MAX_KEY_CHARS]}... ({len(key)} characters)"
