"""Work a node can leave until its outputs are out, on a thread of lower CPU priority.

The skeleton tracker tries its other hypotheses for the next frame after a frame's
skeletons are published. In the loop, that work competed for the cores with the
services still working on the same frame instant (the other cameras' trackers,
the safety supervisor) and delayed them. On an :class:`IdleWorker` thread at a
higher nice value it takes the cores they leave idle, and the node waits for it
before its next frame, so the results are the same as in the loop.

Linux gives each thread its own nice value; elsewhere (or if refused) the thread
runs at the process's priority.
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
    """

    def __init__(self, work: Callable[[], object], name: str, nice: int = 10) -> None:
        if not 0 <= nice <= 19:
            raise ValueError(f"idle worker nice = {nice}, must be in 0..19")
        self._work = work
        self._nice = nice
        self._cond = threading.Condition()
        self._kicked = False
        self._busy = False
        self._closed = False
        self._error: BaseException | None = None
        #: Runs done.
        self.runs = 0
        #: The thread's nice value once it runs (None before, or if it could not be set).
        self.thread_nice: int | None = None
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
        if self._nice == 0:
            return
        try:
            tid = threading.get_native_id()
            now = os.getpriority(os.PRIO_PROCESS, tid)
            os.setpriority(os.PRIO_PROCESS, tid, min(19, now + self._nice))
            self.thread_nice = os.getpriority(os.PRIO_PROCESS, tid)
        except (OSError, AttributeError) as exc:
            log.warning("idle worker %s runs at normal priority: %s", self._thread.name, exc)
