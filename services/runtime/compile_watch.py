"""Counting the numba kernels a process compiles while it runs.

Every kernel a service calls should have been compiled before the service started
(``tools.warm_up``) and be loaded from numba's disk cache in a moment; one that
is compiled in a running service holds that service's thread for seconds. numba
announces each real compilation (a cache miss; a cache load is not announced) as a
``numba:compile`` event, so a listener counts them and the heartbeat carries the
count: a health monitor, the demo's report and the tests see it.
"""

from __future__ import annotations

import logging
import sys
import threading
from typing import Any

__all__ = ["CompileWatch", "process_compile_watch"]

log = logging.getLogger(__name__)


class CompileWatch:
    """Counts numba compilations in this process once :meth:`install` ran."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._count = 0
        self._names: list[str] = []
        self._installed = False

    @property
    def count(self) -> int:
        """Kernels compiled (cache misses) since :meth:`install`."""
        with self._lock:
            return self._count

    @property
    def names(self) -> list[str]:
        """Their qualified names, in order."""
        with self._lock:
            return list(self._names)

    def install(self) -> bool:
        """Start counting; False (nothing to count) where numba is not loaded. A
        process that has not imported numba by the time its node runs calls no
        compiled kernel."""
        if self._installed or "numba" not in sys.modules:
            return self._installed
        from numba.core import event

        watch = self

        class _Listener(event.Listener):
            def on_start(self, ev: Any) -> None:
                disp = (ev.data or {}).get("dispatcher")
                func = getattr(disp, "py_func", None)
                name = f"{getattr(func, '__module__', '?')}.{getattr(func, '__qualname__', '?')}"
                with watch._lock:
                    watch._count += 1
                    watch._names.append(name)
                log.warning(
                    "compiling %s while running: the warm-up did not compile it "
                    "(hricell warm-up --config CELL)",
                    name,
                )

            def on_end(self, ev: Any) -> None:
                pass

        event.register("numba:compile", _Listener())
        self._installed = True
        return True


_process_watch: CompileWatch | None = None
_process_lock = threading.Lock()


def process_compile_watch() -> CompileWatch:
    """The process's one watch, installed (if numba is loaded) on first use: every node
    of a process reports the same count."""
    global _process_watch
    with _process_lock:
        if _process_watch is None:
            _process_watch = CompileWatch()
    _process_watch.install()
    return _process_watch
