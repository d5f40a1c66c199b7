"""Work a node can leave until its outputs are out, on a thread of lower CPU priority.

The skeleton tracker tries its other hypotheses for the next frame after a frame's
skeletons are published. In the loop, that work competed for the cores with the
services still working on the same frame instant (the other cameras' trackers,
the safety supervisor) and delayed them. On an :class:`IdleWorker` thread at a
higher nice value it takes the cores they leave idle.

Linux gives each thread its own nice value and scheduling policy; elsewhere (or
if refused) the thread runs at the process's priority. With ``sched_idle`` the
thread is also ``SCHED_IDLE``: it runs only on a core nothing else wants, and any
other thread that wakes takes the core from it at once.

Such a thread can be starved for as long as the machine is busy (another program
at normal priority on every core is enough), so nobody may wait for it without a
bound: :meth:`IdleWorker.collect` waits at most its timeout, and work that has not
finished by then is abandoned (its result is dropped when it ends) rather than
holding the node, its next frame or its stop.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable
from typing import Generic, TypeVar

__all__ = ["IdleWorker"]

log = logging.getLogger(__name__)

T = TypeVar("T")


class IdleWorker(Generic[T]):
    """Runs one job at a time on its own thread.

    Args:
        name: The thread's name.
        nice: Added to the thread's nice value (0: the process's priority).
        sched_idle: Also run it under ``SCHED_IDLE`` (Linux).
    """

    def __init__(self, name: str, nice: int = 10, sched_idle: bool = False) -> None:
        if not 0 <= nice <= 19:
            raise ValueError(f"idle worker nice = {nice}, must be in 0..19")
        self._nice = nice
        self._sched_idle = sched_idle
        self._cond = threading.Condition()
        self._job: Callable[[], T] | None = None
        self._busy = False
        #: Whether the job running (or queued) is still wanted by a caller.
        self._wanted = False
        self._done = False
        self._result: T | None = None
        self._error: BaseException | None = None
        self._closed = False
        #: Jobs run to their end (abandoned ones included).
        self.runs = 0
        #: Jobs abandoned by :meth:`collect` because they had not ended in time.
        self.abandoned = 0
        #: The thread's nice value once it runs (None before, or if it could not be set).
        self.thread_nice: int | None = None
        #: Whether the thread runs under ``SCHED_IDLE`` (once it runs).
        self.thread_sched_idle = False
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    @property
    def busy(self) -> bool:
        """Whether a job (wanted or abandoned) has yet to end."""
        with self._cond:
            return self._busy or self._job is not None

    def submit(self, job: Callable[[], T]) -> bool:
        """Run ``job`` as soon as the thread can; False (and nothing queued) while an
        earlier job has yet to end, or its result to be collected."""
        with self._cond:
            if self._closed:
                raise RuntimeError("idle worker submitted to after close")
            if self._busy or self._job is not None or self._done:
                return False
            self._job, self._wanted = job, True
            self._cond.notify_all()
            return True

    def collect(self, timeout_s: float | None = None) -> tuple[bool, T | None]:
        """The result of the job submitted last, waiting up to ``timeout_s`` (None: no
        bound) for it; re-raises what it raised.

        Returns:
            ``(True, result)`` once it has run (``(True, None)`` if no job was
            submitted since the last collect); ``(False, None)`` if it is still
            running: it is then abandoned, and its result dropped when it ends.
        """
        with self._cond:
            if not self._wanted:
                return True, None
            if not self._cond.wait_for(lambda: self._done, timeout_s):
                self._wanted = False
                self.abandoned += 1
                return False, None
            result, err = self._result, self._error
            self._done, self._wanted, self._result, self._error = False, False, None, None
        if err is not None:
            raise err
        return True, result

    def close(self, timeout_s: float = 2.0) -> bool:
        """Let the job running end (up to ``timeout_s``), then stop the thread; True if
        the thread ended. A starved job is left behind on its daemon thread rather than
        holding the process's exit."""
        with self._cond:
            self._closed = True
            self._job = None  # one queued and not yet started is dropped
            self._cond.notify_all()
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def _loop(self) -> None:
        self._lower_priority()
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._job is not None or self._closed)
                job, self._job = self._job, None
                if job is None:
                    return
                self._busy = True
            result: T | None = None
            error: BaseException | None = None
            try:
                result = job()
            except BaseException as exc:  # handed to the node's thread by collect()
                error = exc
            with self._cond:
                self._busy = False
                self.runs += 1
                if self._wanted:
                    self._done, self._result, self._error = True, result, error
                elif error is not None:
                    log.warning("abandoned idle work %s failed: %r", self._thread.name, error)
                self._cond.notify_all()

    def _lower_priority(self) -> None:
        try:
            tid = threading.get_native_id()
            if self._nice:
                now = os.getpriority(os.PRIO_PROCESS, tid)
                os.setpriority(os.PRIO_PROCESS, tid, min(19, now + self._nice))
                self.thread_nice = os.getpriority(os.PRIO_PROCESS, tid)
            if self._sched_idle:
                os.sched_setscheduler(tid, os.SCHED_IDLE, os.sched_param(0))
                self.thread_sched_idle = os.sched_getscheduler(tid) == os.SCHED_IDLE
        except (OSError, AttributeError) as exc:
            log.warning("idle worker %s runs at normal priority: %s", self._thread.name, exc)
