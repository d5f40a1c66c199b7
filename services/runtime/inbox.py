"""A bounded, per-key inbox that drops the oldest message rather than queueing.

Services want the freshest data: when a key floods, its oldest entries are
dropped (and counted) while other keys keep their place. Entries are also bounded
in bytes (the payload of raw samples and images), so a deep inbox of large frames
cannot take the process's memory.
"""

from __future__ import annotations

import itertools
import threading
from collections import deque
from collections.abc import Callable
from typing import Any

__all__ = ["Inbox", "payload_size"]


def payload_size(item: Any) -> int:
    """The bytes an entry holds that matter for memory: a raw sample's payload, a
    message's ``data`` (images), else 0."""
    data = getattr(item, "payload", None)
    if not isinstance(data, bytes | bytearray | memoryview):
        data = getattr(item, "data", None)
    return len(data) if isinstance(data, bytes | bytearray | memoryview) else 0


class Inbox:
    """Per-key bounded FIFO with arrival order across keys.

    Args:
        depth: Entries kept per key; older ones are dropped.
        max_bytes: Bytes kept over all keys (as ``size_of`` counts them); past it the
            oldest entries are dropped, whatever their key, but never the newest of a
            key. ``None``: no byte bound.
        size_of: The bytes of one entry.
    """

    def __init__(
        self,
        depth: int,
        max_bytes: int | None = None,
        size_of: Callable[[Any], int] = payload_size,
    ) -> None:
        if depth < 1:
            raise ValueError(f"inbox depth = {depth}, must be >= 1")
        if max_bytes is not None and max_bytes < 1:
            raise ValueError(f"inbox max_bytes = {max_bytes}, must be >= 1")
        self._depth = depth
        self._max_bytes = max_bytes
        self._size_of = size_of
        self._bytes = 0
        self._queues: dict[str, deque[tuple[int, int, Any]]] = {}
        self._dropped: dict[str, int] = {}
        self._seq = itertools.count()
        self._cond = threading.Condition()

    def put(self, key: str, item: Any) -> None:
        """Add ``item`` under ``key``, dropping that key's oldest entry if full (and the
        oldest entries of any key while over the byte bound)."""
        size = self._size_of(item) if self._max_bytes is not None else 0
        with self._cond:
            q = self._queues.get(key)
            if q is None:
                q = self._queues[key] = deque()
            if len(q) >= self._depth:
                self._drop(key, q)
            q.append((next(self._seq), size, item))
            self._bytes += size
            if self._max_bytes is not None:
                while self._bytes > self._max_bytes:
                    # The oldest entry that is not the newest of its key.
                    older = [(k, d) for k, d in self._queues.items() if len(d) > 1]
                    if not older:
                        break
                    k, d = min(older, key=lambda kd: kd[1][0][0])
                    self._drop(k, d)
            self._cond.notify()

    def _drop(self, key: str, q: deque[tuple[int, int, Any]]) -> None:
        _, size, _ = q.popleft()
        self._bytes -= size
        self._dropped[key] = self._dropped.get(key, 0) + 1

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
            _, size, item = self._queues[key].popleft()
            self._bytes -= size
            return key, item

    def _any(self) -> bool:
        return any(self._queues.values())

    def dropped(self) -> dict[str, int]:
        """Entries dropped per key because the key's queue (or the byte bound) was full."""
        with self._cond:
            return dict(self._dropped)

    @property
    def bytes(self) -> int:
        """Bytes held now (as ``size_of`` counts them; 0 without a byte bound)."""
        with self._cond:
            return self._bytes

    def __len__(self) -> int:
        with self._cond:
            return sum(len(q) for q in self._queues.values())
