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

__all__ = ["preload_cached_kernels", "uncached_kernels"]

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


def uncached_kernels(prefixes: tuple[str, ...]) -> list[str]:
    """The cached kernels (``cache=True``, not inlined) defined at module level in the
    loaded modules whose names start with ``prefixes`` that have no signature in their
    cache index for their current source: what a service would still compile.

    A kernel whose index cannot be read counts as uncached (the caller then warms it
    up). Kernels made inside a function are not seen; they are compiled by the same
    warm-up as their module's others.
    """
    if "numba" not in sys.modules:
        return []
    missing: list[str] = []
    for disp in _dispatchers(prefixes):
        if disp.targetoptions.get("inline") == "always":
            continue
        cache = disp._cache
        if type(cache).__name__ == "NullCache":  # not cache=True: compiled in the process
            continue
        try:
            if cache._cache_file._load_index():
                continue
        except Exception as exc:  # numba's internals moved: assume it needs compiling
            log.debug("cache index of %s unreadable: %r", disp.py_func.__qualname__, exc)
        missing.append(f"{disp.py_func.__module__}.{disp.py_func.__qualname__}")
    return missing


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
