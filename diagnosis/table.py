"""The plain table contract of ``hricell diagnose --expected CSV --measured CSV``.

Comma-separated, one header row. The first column is time in seconds, ``t_s``,
strictly increasing (not necessarily uniform; the two files may be sampled at
different instants). The other columns are channels: joint positions ``q<i>_rad``
(i = 1..n, contiguous from 1), the Cartesian tool position ``x_m``, ``y_m``,
``z_m``, and joint torques ``tau<i>_nm`` (N m, :mod:`diagnosis.torque`). Columns with
other names are ignored with a warning. Anything malformed
raises :class:`TableError` whose text is ``file:line:column: what is wrong``
(lines and columns 1-based).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bus.errors import HricellError

__all__ = ["JointTable", "TableError", "common_channels", "read_table", "write_table"]

Array = NDArray[np.float64]

_JOINT = re.compile(r"^q([1-9][0-9]*)_rad$")
_TORQUE = re.compile(r"^tau([1-9][0-9]*)_nm$")
_TOOL = ("x_m", "y_m", "z_m")


class TableError(HricellError):
    """A malformed table; ``str()`` is ``file:line:column: what is wrong``."""

    def __init__(self, path: str | Path, line: int, column: int, what: str) -> None:
        super().__init__(f"{path}:{line}:{column}: {what}")
        self.path, self.line, self.column, self.what = str(path), line, column, what


@dataclass
class JointTable:
    """Channels sampled at times ``t_s``.

    Attributes:
        t_s: Sample times, s, strictly increasing.
        names: Channel names (``q1_rad``.., ``x_m``..), in file order.
        values: ``len(t_s) x len(names)``.
        warnings: What was ignored while reading.
        path: Where it came from ("" if built in memory).
    """

    t_s: Array
    names: list[str]
    values: Array
    warnings: list[str] = field(default_factory=list)
    path: str = ""

    def column(self, name: str) -> Array:
        """One channel's samples."""
        col: Array = self.values[:, self.names.index(name)]
        return col

    @property
    def joint_names(self) -> list[str]:
        """The ``q<i>_rad`` channels in joint order."""
        return sorted((n for n in self.names if _JOINT.match(n)), key=_joint_index)

    @property
    def torque_names(self) -> list[str]:
        """The ``tau<i>_nm`` channels in joint order."""
        found = [(int(m.group(1)), n) for n in self.names if (m := _TORQUE.match(n))]
        return [n for _, n in sorted(found)]

    @property
    def duration_s(self) -> float:
        """Time span of the samples."""
        return float(self.t_s[-1] - self.t_s[0]) if len(self.t_s) else 0.0


def _joint_index(name: str) -> int:
    m = _JOINT.match(name)
    return int(m.group(1)) if m else 0


def _parse_header(path: Path, header: str) -> tuple[list[int], list[str], list[str]]:
    cells = [c.strip() for c in header.rstrip("\r\n").split(",")]
    if not cells or cells[0] != "t_s":
        raise TableError(path, 1, 1, f"the first column must be 't_s' (found {cells[0]!r})")
    keep: list[int] = []
    names: list[str] = []
    warnings: list[str] = []
    seen: dict[str, int] = {"t_s": 1}
    for i, name in enumerate(cells[1:], start=2):
        if not name:
            raise TableError(path, 1, i, "empty column name")
        if name in seen:
            raise TableError(path, 1, i, f"column {name!r} repeats column {seen[name]}")
        seen[name] = i
        if _JOINT.match(name) or name in _TOOL or _TORQUE.match(name):
            keep.append(i - 1)
            names.append(name)
        else:
            warnings.append(f"{path}:1:{i}: column {name!r} is not a known channel; ignored")
    joints = sorted(_joint_index(n) for n in names if _JOINT.match(n))
    if joints and joints != list(range(1, len(joints) + 1)):
        missing = sorted(set(range(1, max(joints) + 1)) - set(joints))
        raise TableError(
            path,
            1,
            1,
            f"joint columns must be q1_rad..q{len(joints)}_rad; missing q{missing[0]}_rad",
        )
    if not names:
        raise TableError(path, 1, 1, "no channel columns (q<i>_rad, x_m, y_m, z_m, tau<i>_nm)")
    return keep, names, warnings


#: Largest magnitude of a channel value (rad or m) and of a time stamp (s) a table holds.
MAX_VALUE = 1e6
MAX_TIME_S = 1e10


def read_table(path: str | Path) -> JointTable:
    """Read and check one table file.

    Raises:
        TableError: ``file:line:column: what is wrong``.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TableError(p, 1, 1, f"cannot read: {exc}") from None
    lines = text.splitlines()
    if not lines:
        raise TableError(p, 1, 1, "empty file (expected a header row starting with t_s)")
    keep, names, warnings = _parse_header(p, lines[0])
    ncols = len(lines[0].split(","))
    times: list[float] = []
    rows: list[list[float]] = []
    for ln, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != ncols:
            col = len(cells) + 1 if len(cells) < ncols else ncols + 1
            raise TableError(p, ln, col, f"{len(cells)} fields, the header has {ncols}")
        values: list[float] = []
        for ci in [0, *keep]:
            raw = cells[ci].strip()
            try:
                v = float(raw)
            except ValueError:
                raise TableError(p, ln, ci + 1, f"not a number: {raw!r}") from None
            if not math.isfinite(v):
                raise TableError(p, ln, ci + 1, f"not a finite number: {raw!r}")
            limit = MAX_TIME_S if ci == 0 else MAX_VALUE
            if abs(v) > limit:
                # Finite, but the fits would overflow on it and fail far from the file.
                what = "a time" if ci == 0 else "a position (rad or m)"
                raise TableError(
                    p, ln, ci + 1, f"{raw} is out of range for {what}: |value| <= {limit:g}"
                )
            values.append(v)
        if times and values[0] <= times[-1]:
            raise TableError(
                p, ln, 1, f"t_s = {values[0]:g} does not increase (previous {times[-1]:g})"
            )
        times.append(values[0])
        rows.append(values[1:])
    if len(times) < 10:
        raise TableError(p, len(lines) + 1, 1, f"only {len(times)} data rows; need at least 10")
    return JointTable(
        np.asarray(times), names, np.asarray(rows, dtype=float), warnings, path=str(p)
    )


def common_channels(expected: JointTable, measured: JointTable) -> tuple[list[str], list[str]]:
    """(position channels in both tables in joint-then-tool order, warnings about the
    others; torque channels are the torque diagnosis's, which may take the expected
    ones from the arm's model)."""
    both = set(expected.names) & set(measured.names)
    order = [n for n in expected.joint_names if n in both] + [n for n in _TOOL if n in both]
    warnings = [
        f"{t.path or 'table'}: channel {n!r} is not in the other file; ignored"
        for t in (expected, measured)
        for n in t.names
        if n not in both and not _TORQUE.match(n)
    ]
    return order, warnings


def write_table(path: str | Path, t_s: Array, names: list[str], values: Array) -> None:
    """Write a table in the contract's format (``%.9g``)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    data = np.column_stack([t_s, values])
    header = ",".join(["t_s", *names])
    np.savetxt(p, data, delimiter=",", header=header, comments="", fmt="%.10g")
