"""A bounded, per-key inbox that drops the oldest message rather than queueing.

Services want the freshest data: when a key floods, its oldest entries are
dropped (and counted) while other keys keep their place.
"""

from __future__ import annotations

import itertools
import threading
from collections import deque
from typing import Any

__all__ = ["Inbox"]


class Inbox:
    """Per-key bounded FIFO with arrival order across keys.

    Args:
        depth: Entries kept per key; older ones are dropped.
    """

    def __init__(self, depth: int) -> None:
        if depth < 1:
            raise ValueError(f"inbox depth = {depth}, must be >= 1")
        self._depth = depth
        self._queues: dict[str, deque[tuple[int, Any]]] = {}
        self._dropped: dict[str, int] = {}
        self._seq = itertools.count()
        self._cond = threading.Condition()

    def put(self, key: str, item: Any) -> None:
        """Add ``item`` under ``key``, dropping that key's oldest entry if full."""
        with self._cond:
            q = self._queues.get(key)
            if q is None:
                q = self._queues[key] = deque()
            if len(q) >= self._depth:
                q.popleft()
                self._dropped[key] = self._dropped.get(key, 0) + 1
            q.append((next(self._seq), item))
            self._cond.notify()

    def get(self, timeout_s: float) -> tuple[str, Any] | None:
        """The oldest entry over all keys, waiting up to ``timeout_s``; ``None`` on timeout."""
        with self._cond:
            if not self._any():
                self._cond.wait(max(0.0, timeout_s))
                if not self._any():
                    return None
            key = min(
                (k for k, q in self._queues.items() if q), key=lambda k: self._queues[k][0][0]
            )
            return key, self._queues[key].popleft()[1]

    def _any(self) -> bool:
        return any(self._queues.values())

    def dropped(self) -> dict[str, int]:
        """Entries dropped per key because the key's queue was full."""
        with self._cond:
            return dict(self._dropped)

    def __len__(self) -> int:
        with self._cond:
            return sum(len(q) for q in self._queues.values())
