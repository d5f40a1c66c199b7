"""Typed configuration loading: TOML text -> frozen msgspec structs.

A wrong or missing field is reported as ``file:field: what is wrong, what is
allowed`` (a :class:`~bus.errors.ConfigError`), never as a traceback from deep
inside a service.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any, TypeVar

import msgspec

from bus.errors import ConfigError

__all__ = ["StrictConfig", "convert_config", "load_toml", "read_toml"]


class StrictConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The base of every config table: immutable, keyword-only, and an unknown key is an
    error (a typo in a TOML file is named, never silently ignored)."""


T = TypeVar("T")

_PATH_RE = re.compile(r" - at `\$(?P<path>[^`]*)`$")


def _split_msgspec_error(message: str) -> tuple[str, str]:
    """Split msgspec's ``"problem - at `$.a.b[0]`"`` into (``a.b[0]``, problem)."""
    match = _PATH_RE.search(message)
    if match is None:
        return "", message
    path = match.group("path").lstrip(".")
    return path, message[: match.start()]


def _explain(problem: str, target: type) -> str:
    """Add the allowed options to msgspec's terse messages where we know them."""
    if problem.startswith("Object missing required field"):
        return problem.replace("Object missing required field", "missing required field")
    if problem.startswith("Object contains unknown field"):
        fields = getattr(target, "__struct_fields__", ())
        if fields:
            return f"{problem}; allowed fields: {', '.join(fields)}"
    return problem


def convert_config(data: Any, target: type[T], *, file: str, prefix: str = "") -> T:
    """Validate an already-parsed mapping into ``target``.

    Args:
        data: Parsed TOML (dicts, lists, scalars).
        target: The msgspec struct type to build.
        file: File name used in error messages.
        prefix: Dotted path of ``data`` inside the file (for nested sections).

    Returns:
        The validated, frozen config object.

    Raises:
        ConfigError: A field is missing, unknown, wrong-typed or out of range.
    """
    try:
        return msgspec.convert(data, target, strict=True)
    except msgspec.ValidationError as exc:
        path, problem = _split_msgspec_error(str(exc))
        field = ".".join(p for p in (prefix, path) if p)
        raise ConfigError(file, field, _explain(problem, target)) from None
    except (ValueError, TypeError) as exc:  # raised by a struct's __post_init__
        raise ConfigError(file, prefix, str(exc)) from None


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file into plain Python data.

    Raises:
        ConfigError: The file is missing or is not valid TOML.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(str(p), "", "file not found") from None
    except OSError as exc:
        raise ConfigError(str(p), "", f"cannot read: {exc.strerror}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), "", f"not valid TOML: {exc}") from None


def load_toml(path: str | Path, target: type[T]) -> T:
    """Load and validate a TOML file into ``target``.

    Args:
        path: The TOML file.
        target: The msgspec struct type describing the file.

    Returns:
        The validated config.

    Raises:
        ConfigError: The file is missing, unparsable, or a field is invalid.
    """
    return convert_config(read_toml(path), target, file=str(path))
