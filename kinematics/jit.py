"""The one switch between compiled kernels (numba) and the same functions as plain Python.

Every library kernel is decorated with this module's :func:`njit` instead of numba's.
By default it is numba's ``njit`` itself, so kernels, their disk cache and the warm-up
are numba's. A process that calls its few kernels a few times a second at most (the
event handler's IK, the AR overlay's arm placement: ``services.registry.Kind.compiled``)
calls :func:`interpret_kernels` first, before any kernel module is imported: the
decorator then returns each function unchanged and numba is never imported, so the
process maps no LLVM and no numba (docs/demo.md's cost table). numba's own
``NUMBA_DISABLE_JIT=1`` gives the same functions but still loads numba.

It lives in the lowest numeric room so every library (sensors, perception, safety, sim,
diagnosis) can use it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, overload

from kinematics.errors import KinematicsError

__all__ = ["KernelModeError", "interpret_kernels", "kernels_interpreted", "njit"]

F = TypeVar("F", bound=Callable[..., Any])

_interpreted = False
_compiled_defined: list[str] = []


class KernelModeError(KinematicsError):
    """The kernel mode was changed after kernels had been compiled in the other mode.

    Attributes:
        defined: Qualified names of the kernels already defined as compiled.
    """

    def __init__(self, defined: list[str]) -> None:
        self.defined = list(defined)
        shown = ", ".join(defined[:3]) + (" ..." if len(defined) > 3 else "")
        super().__init__(
            f"interpret_kernels() called after {len(defined)} kernels were defined compiled "
            f"({shown}): call it before importing any kernel module"
        )


def interpret_kernels() -> None:
    """From now on :func:`njit` returns functions unchanged and never imports numba.

    Raises:
        KernelModeError: A kernel was already defined as compiled in this process.
    """
    global _interpreted
    if _compiled_defined:
        raise KernelModeError(_compiled_defined)
    _interpreted = True


def kernels_interpreted() -> bool:
    """True once :func:`interpret_kernels` was called in this process."""
    return _interpreted


@overload
def njit(func: F, /) -> F: ...


@overload
def njit(**options: Any) -> Callable[[F], F]: ...


def njit(func: F | None = None, /, **options: Any) -> F | Callable[[F], F]:
    """numba's ``njit`` (``@njit`` or ``@njit(cache=True, ...)``), or, after
    :func:`interpret_kernels`, the function itself."""

    def decorate(f: F) -> F:
        if _interpreted:
            return f
        import numba  # only here, so an interpreted process never loads LLVM

        _compiled_defined.append(f"{f.__module__}.{f.__qualname__}")
        return numba.njit(**options)(f)  # type: ignore[no-any-return]

    return decorate if func is None else decorate(func)
