"""Work a node can leave until its outputs are out, on a thread of lower CPU priority.

The skeleton tracker tries its other hypotheses for the next frame after a frame's
skeletons are published. In the loop, that work competed for the cores with the
services still working on the same frame instant (the other cameras' trackers,
the safety supervisor) and delayed them. On an :class:`IdleWorker` thread at a
higher nice value it takes the cores they leave idle, and the node waits for it
before its next frame, so the results are the same as in the loop.

Linux gives each thread its own nice value and scheduling policy; elsewhere (or
if refused) the thread runs at the process's priority. With ``sched_idle`` the
thread is also ``SCHED_IDLE``: it runs only on a core nothing else wants, and any
other thread that wakes takes the core from it at once. At nice +10 alone the
kernel let it finish its time slice first: on the pipeline benchmark's 2-camera
instants the supervisor's stage p99 was 4.3-5.0 ms with nice alone and 3.0-4.1 ms
with ``SCHED_IDLE`` (three interleaved 20 s runs each). A starved thread cannot
starve the node: the node waits for it before its next input.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable

__all__ = ["IdleWorker"]

log = logging.getLogger(__name__)


class IdleWorker:
    """Runs ``work`` on its own thread each time it is kicked.

    Args:
        work: What to run (no arguments; its result is dropped).
        name: The thread's name.
        nice: Added to the thread's nice value (0: the process's priority).
        sched_idle: Also run it under ``SCHED_IDLE`` (Linux).
    """

    def __init__(
        self, work: Callable[[], object], name: str, nice: int = 10, sched_idle: bool = False
    ) -> None:
        if not 0 <= nice <= 19:
            raise ValueError(f"idle worker nice = {nice}, must be in 0..19")
        self._work = work
        self._nice = nice
        self._sched_idle = sched_idle
        self._cond = threading.Condition()
        self._kicked = False
        self._busy = False
        self._closed = False
        self._error: BaseException | None = None
        #: Runs done.
        self.runs = 0
        #: The thread's nice value once it runs (None before, or if it could not be set).
        self.thread_nice: int | None = None
        #: Whether the thread runs under ``SCHED_IDLE`` (once it runs).
        self.thread_sched_idle = False
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def kick(self) -> None:
        """Run the work (again) as soon as the thread can."""
        with self._cond:
            if self._closed:
                raise RuntimeError("idle worker kicked after close")
            self._kicked = True
            self._cond.notify_all()

    def wait(self) -> None:
        """Block until every kick so far has run; re-raise what the work raised."""
        with self._cond:
            while self._kicked or self._busy:
                self._cond.wait()
            err, self._error = self._error, None
        if err is not None:
            raise err

    def close(self) -> None:
        """Finish the work kicked so far, then stop the thread."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join()

    def _loop(self) -> None:
        self._lower_priority()
        while True:
            with self._cond:
                while not self._kicked and not self._closed:
                    self._cond.wait()
                if not self._kicked:
                    return
                self._kicked, self._busy = False, True
            try:
                self._work()
            except BaseException as exc:  # handed to the node's thread by wait()
                with self._cond:
                    self._error = exc
            finally:
                with self._cond:
                    self._busy = False
                    self.runs += 1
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
