"""Loading a service's cached numba kernels before its loop starts.

numba loads a kernel's machine code from its disk cache the first time the kernel is
called, and loading costs a few tens of milliseconds each: a tracker whose first
person appears mid-run loads some twenty kernels at once and holds that frame for
most of a second. A service that loads, before its first input, every kernel its
modules define (each signature the warm-up left in the cache) pays that once while
it reports ``starting``.

This reads the signatures numba keeps in a kernel's cache index through numba's own
cache object (``Dispatcher._cache``): numba has no public call for it. Any failure
leaves the kernel to load on first use, as without this.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Iterable
from typing import Any

__all__ = ["preload_cached_kernels"]

log = logging.getLogger(__name__)


def _dispatchers(prefixes: tuple[str, ...]) -> Iterable[Any]:
    from numba.core.dispatcher import Dispatcher

    seen: set[int] = set()
    for name, module in list(sys.modules.items()):
        if not name.startswith(prefixes) or module is None:
            continue
        for value in list(vars(module).values()):
            if isinstance(value, Dispatcher) and id(value) not in seen:
                seen.add(id(value))
                yield value


def preload_cached_kernels(prefixes: tuple[str, ...]) -> int:
    """Load the cached machine code of every kernel defined at module level in the
    loaded modules whose names start with ``prefixes``, for each signature in its
    cache index; the signatures loaded. A stale entry (the source changed since) is
    not in the index numba reads, so nothing is compiled here that a first call would
    not have compiled."""
    if "numba" not in sys.modules:
        return 0
    loaded = 0
    for disp in _dispatchers(prefixes):
        if disp.targetoptions.get("inline") == "always":
            continue  # compiled into its callers, never called alone
        try:
            for key in disp._cache._cache_file._load_index():
                sig = key[0]  # the argument types the warm-up compiled it for
                if tuple(sig) not in disp.overloads:
                    disp.compile(sig)  # numba's own path: a cache hit loads it
                    loaded += 1
        except Exception as exc:  # numba's internals moved: load on first use instead
            log.debug("not preloaded %s: %r", getattr(disp, "__name__", disp), exc)
    return loaded
