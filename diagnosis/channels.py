"""What a channel is, from its name and its samples: its unit (the column suffix), its
resolution (a quantised stream's step) and whether it moves at all.

A logged channel is often quantised: a controller that writes positions in 0.01 mm
steps, an encoder's counts. Its values sit on a grid, and the rounding adds noise of
``step / sqrt(12)`` (uniform over one step) that no smooth effect explains; a noise
floor estimated from second differences of such a stream can come out near zero (most
differences are 0), so the floor is never let below the rounding noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from diagnosis.locate import noise_floor

__all__ = [
    "ChannelCheck",
    "Unit",
    "check_channel",
    "frozen",
    "quantisation_sigma",
    "resolution",
    "unit_of",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Unit:
    """A channel's SI unit and how it is printed.

    Attributes:
        si: The SI unit of the values (``rad``, ``m``, ``N m``, ``rad/s``; "" unknown).
        shown: The unit printed (``mrad``, ``mm``, ...).
        scale: Printed value per SI value (1000 for mrad).
    """

    si: str
    shown: str
    scale: float

    def format(self, value_si: float) -> str:
        """``value_si`` in the printed unit, three significant digits."""
        return f"{value_si * self.scale:.3g} {self.shown}".rstrip()


#: Column suffix -> unit, longest suffix first (``_rad_s`` before ``_s``).
_UNITS = (
    ("_rad_s", Unit("rad/s", "mrad/s", 1e3)),
    ("_rad", Unit("rad", "mrad", 1e3)),
    ("_nm", Unit("N m", "N m", 1.0)),
    ("_m", Unit("m", "mm", 1e3)),
)
_UNKNOWN = Unit("", "", 1.0)


def unit_of(channel: str) -> Unit:
    """The unit of a channel named with its suffix (``q1_rad``, ``x_m``, ``tau1_nm``,
    ``qd1_rad_s``); unitless where the suffix is none of those."""
    for suffix, unit in _UNITS:
        if channel.endswith(suffix):
            return unit
    return _UNKNOWN


def resolution(values: Array, max_off_grid: float = 0.01) -> float:
    """The step of a quantised stream, 0 for a continuous one.

    The values are quantised when the gaps between their distinct values are whole
    multiples of the smallest gap (within 1e-3 of it, allowing decimal text read as
    binary floats), for all but ``max_off_grid`` of the gaps.

    Args:
        values: One channel's samples.
        max_off_grid: Share of gaps allowed off the grid.

    Returns:
        The step, in the values' unit; 0 when the stream is continuous or has fewer
        than three distinct values (its step cannot be told).
    """
    v = np.unique(values[np.isfinite(values)])
    if len(v) < 3:
        return 0.0
    gaps = np.diff(v)
    span = float(v[-1] - v[0])
    gaps = gaps[gaps > span * 1e-12]
    if len(gaps) < 2:
        return 0.0
    step = float(np.min(gaps))
    ratio = gaps / step
    off = np.abs(ratio - np.round(ratio)) > 1e-3
    # A continuous stream has no grid: its smallest gap is a near-coincidence, and
    # nearly every other gap is some irrational multiple of it.
    return step if float(np.mean(off)) <= max_off_grid else 0.0


def quantisation_sigma(*steps: float) -> float:
    """The rounding noise of a residual between streams quantised with ``steps``:
    ``sqrt(sum step^2) / sqrt(12)`` (each a uniform error over its step)."""
    return math.sqrt(sum(s * s for s in steps)) / math.sqrt(12.0)


def frozen(values: Array, step: float = 0.0) -> bool:
    """True when a stream never changes: every sample equal, or within one step of its
    grid (a quantised value flickering by one count is a stream standing still)."""
    v = values[np.isfinite(values)]
    if len(v) == 0:
        return True
    return float(np.ptp(v)) <= max(step, 0.0) * (1.0 + 1e-9)


@dataclass(frozen=True)
class ChannelCheck:
    """One channel of a pair of streams, before anything is fitted.

    Attributes:
        name: The channel (``q1_rad``).
        unit: Its unit.
        expected_step: The expected stream's resolution (0: continuous).
        measured_step: The measured stream's resolution (0: continuous).
        still: Which stream stands still while the other moves (``expected``,
            ``measured``), ``both`` when neither moves, "" when both move.
        expected_range: Peak to peak of the expected stream, SI unit.
        measured_range: Peak to peak of the measured stream, SI unit.
        offset: Median of the measured minus median of the expected, SI unit.
    """

    name: str
    unit: Unit
    expected_step: float
    measured_step: float
    still: str
    expected_range: float
    measured_range: float
    offset: float

    @property
    def quantised(self) -> bool:
        """Either stream is quantised."""
        return self.expected_step > 0 or self.measured_step > 0

    @property
    def quantisation_sigma(self) -> float:
        """The residual's rounding noise, SI unit (0 for continuous streams)."""
        return quantisation_sigma(self.expected_step, self.measured_step)

    @property
    def comparable(self) -> bool:
        """Whether effects can be fitted to it: both streams move."""
        return self.still == ""

    @property
    def agrees(self) -> bool:
        """A channel constant in both streams, at the same value (within a step)."""
        tol = max(self.expected_step, self.measured_step, 1e-12)
        return self.still == "both" and abs(self.offset) <= tol

    def describe(self) -> str:
        """What is wrong with a channel that is not comparable."""
        e, m = self.unit.format(self.expected_range), self.unit.format(self.measured_range)
        if self.still == "expected":
            return f"expected frozen while measured moves (range {e} against {m})"
        if self.still == "measured":
            return f"measured frozen while expected moves (range {m} against {e})"
        if self.still == "both":
            return f"constant in both streams, measured {self.unit.format(self.offset)} off"
        return ""


def _still(x: Array, step: float) -> bool:
    """Standing still: within one step of its grid, or within ten of its own noise."""
    own = float(noise_floor(x[:, None])[0]) if len(x) >= 3 else 0.0
    return frozen(x, max(step, 10.0 * own))


def check_channel(name: str, expected: Array, measured: Array) -> ChannelCheck:
    """Resolution and motion of one channel in the two streams.

    A stream stands still while the other moves when it is within one step, or ten of
    its own noise sigmas, of constant, and the other's range is over ten times larger.
    """
    es, ms = resolution(expected), resolution(measured)
    er = float(np.ptp(expected)) if len(expected) else 0.0
    mr = float(np.ptp(measured)) if len(measured) else 0.0
    e_still, m_still = _still(expected, es), _still(measured, ms)
    still = ""
    if e_still and m_still:
        still = "both"
    elif e_still and mr > 10.0 * max(er, ms, 1e-300):
        still = "expected"
    elif m_still and er > 10.0 * max(mr, es, 1e-300):
        still = "measured"
    offset = float(np.median(measured) - np.median(expected)) if len(measured) else 0.0
    return ChannelCheck(name, unit_of(name), es, ms, still, er, mr, offset)
