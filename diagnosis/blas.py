"""One BLAS thread while diagnosing: the fits multiply tall, thin matrices (thousands
of residuals x a few parameters), where OpenBLAS's threads cost more than they
save; on a loaded 2-core machine they made the diagnosis 5-10x slower. Best effort:
the OpenBLAS builds bundled with numpy and scipy wheels are found by file name and
their thread count set through ctypes, then restored; anything else is left alone.
"""

from __future__ import annotations

import ctypes
import glob
import os
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

__all__ = ["single_blas_thread"]

_SETTERS = (
    "scipy_openblas_set_num_threads64_",
    "scipy_openblas_set_num_threads",
    "openblas_set_num_threads",
)
_GETTERS = (
    "scipy_openblas_get_num_threads64_",
    "scipy_openblas_get_num_threads",
    "openblas_get_num_threads",
)


def _libraries() -> list[tuple[object, object]]:
    base = os.path.dirname(os.path.dirname(np.__file__))
    found = []
    for path in sorted(glob.glob(os.path.join(base, "*.libs", "*openblas*.so*"))):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        setter = next((getattr(lib, n) for n in _SETTERS if hasattr(lib, n)), None)
        getter = next((getattr(lib, n) for n in _GETTERS if hasattr(lib, n)), None)
        if setter is not None and getter is not None:
            found.append((setter, getter))
    return found


_LIBS: list[tuple[object, object]] | None = None


@contextmanager
def single_blas_thread() -> Iterator[None]:
    """Run the body with one OpenBLAS thread, restoring the previous counts."""
    global _LIBS
    if _LIBS is None:
        _LIBS = _libraries()
    before = []
    for setter, getter in _LIBS:
        before.append(int(getter()))  # type: ignore[operator]
        setter(1)  # type: ignore[operator]
    try:
        yield
    finally:
        for (setter, _), n in zip(_LIBS, before, strict=True):
            setter(n)  # type: ignore[operator]
