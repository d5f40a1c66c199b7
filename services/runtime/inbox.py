"""A bounded, per-key inbox that drops the oldest message rather than queueing.

Services want the freshest data: when a key floods, its oldest entries are
dropped (and counted) while other keys keep their place. A key may be split into
lanes (the safety supervisor's: one per skeleton source, so one tracker's burst never
drops another's message). Entries are also bounded in bytes (the payload of raw
samples and images), so a deep inbox of large frames cannot take the process's memory.
"""

from __future__ import annotations

import itertools
import threading
from collections import deque
from collections.abc import Callable
from typing import Any

__all__ = ["MAX_LANES_PER_KEY", "Inbox", "payload_size"]

#: Lanes a key may have; entries of further lanes share the key's own queue, so a
#: sender inventing lanes cannot grow the inbox without bound.
MAX_LANES_PER_KEY = 16


def payload_size(item: Any) -> int:
    """The bytes an entry holds that matter for memory: a raw sample's payload, a
    message's ``data`` (images), else 0."""
    data = getattr(item, "payload", None)
    if not isinstance(data, bytes | bytearray | memoryview):
        data = getattr(item, "data", None)
    return len(data) if isinstance(data, bytes | bytearray | memoryview) else 0


class Inbox:
    """Per-key (and per-lane) bounded FIFO with arrival order across keys.

    Args:
        depth: Entries kept per key (per lane of a key); older ones are dropped.
        max_bytes: Bytes kept over all keys (as ``size_of`` counts them); past it the
            oldest entries are dropped, whatever their key, but never the newest of a
            queue. ``None``: no byte bound.
        size_of: The bytes of one entry.
        depths: Keys whose queues keep another number of entries than ``depth`` (a
            tracker keeps only its camera's newest frame: a frame it could not start
            in time is stale, and working through a backlog would add latency).
    """

    def __init__(
        self,
        depth: int,
        max_bytes: int | None = None,
        size_of: Callable[[Any], int] = payload_size,
        depths: dict[str, int] | None = None,
    ) -> None:
        if depth < 1:
            raise ValueError(f"inbox depth = {depth}, must be >= 1")
        for key, d in (depths or {}).items():
            if d < 1:
                raise ValueError(f"inbox depth of {key} = {d}, must be >= 1")
        self._depths = dict(depths or {})
        if max_bytes is not None and max_bytes < 1:
            raise ValueError(f"inbox max_bytes = {max_bytes}, must be >= 1")
        self._depth = depth
        self._max_bytes = max_bytes
        self._size_of = size_of
        self._bytes = 0
        # Queue name ("key" or "key [lane]") -> (seq, bytes, key, item) entries.
        self._queues: dict[str, deque[tuple[int, int, str, Any]]] = {}
        self._lanes: dict[str, int] = {}
        self._dropped: dict[str, int] = {}
        self._seq = itertools.count()
        self._cond = threading.Condition()

    def put(self, key: str, item: Any, lane: str = "") -> None:
        """Add ``item`` under ``key`` (in ``lane`` of it, if given), dropping that queue's
        oldest entry if full (and the oldest entries of any queue while over the byte
        bound). A key's first :data:`MAX_LANES_PER_KEY` lanes get queues of their own."""
        size = self._size_of(item) if self._max_bytes is not None else 0
        name = f"{key} [{lane}]" if lane else key
        with self._cond:
            q = self._queues.get(name)
            if q is None:
                if lane:
                    lanes = self._lanes.get(key, 0)
                    if lanes >= MAX_LANES_PER_KEY:
                        name, q = key, self._queues.get(key)
                    else:
                        self._lanes[key] = lanes + 1
                if q is None:
                    q = self._queues[name] = deque()
            if len(q) >= self._depths.get(key, self._depth):
                self._drop(name, q)
            q.append((next(self._seq), size, key, item))
            self._bytes += size
            if self._max_bytes is not None:
                while self._bytes > self._max_bytes:
                    # The oldest entry that is not the newest of its queue.
                    older = [(k, d) for k, d in self._queues.items() if len(d) > 1]
                    if not older:
                        break
                    k, d = min(older, key=lambda kd: kd[1][0][0])
                    self._drop(k, d)
            self._cond.notify()

    def _drop(self, name: str, q: deque[tuple[int, int, str, Any]]) -> None:
        _, size, _, _ = q.popleft()
        self._bytes -= size
        self._dropped[name] = self._dropped.get(name, 0) + 1

    def get(self, timeout_s: float) -> tuple[str, Any] | None:
        """The oldest entry over all keys, waiting up to ``timeout_s``; ``None`` on timeout."""
        with self._cond:
            if not self._any():
                self._cond.wait(max(0.0, timeout_s))
                if not self._any():
                    return None
            name = min(
                (k for k, q in self._queues.items() if q), key=lambda k: self._queues[k][0][0]
            )
            q = self._queues[name]
            _, size, key, item = q.popleft()
            self._bytes -= size
            if not q and name == key:
                # Keys are the senders' to choose (a subscription to commands/* takes
                # any chunk): an empty queue kept for each would make every get() scan
                # all the keys ever seen. Lanes keep theirs (their number is bounded).
                del self._queues[name]
            return key, item

    def _any(self) -> bool:
        return any(self._queues.values())

    def dropped(self) -> dict[str, int]:
        """Entries dropped per queue (``key``, or ``key [lane]``) because it (or the byte
        bound) was full."""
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
