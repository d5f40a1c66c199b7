"""Checks on a camera stream before a tracker uses a frame: stamps that go back or do
not advance, a frozen image (the same pixels again with a new stamp), and dropped
frames (gaps in the stamps).

A rejected frame is not tracked, so nothing is published for it: downstream, the
skeletons go stale and the safety supervisor stops the robot at its deadline
(fail closed). Dropped frames are counted but the frames around them are used.

Real depth cameras never repeat a frame bit for bit (their noise changes every
pixel every frame), so one repeat is a freeze. A simulated *ideal* camera over a
still scene does repeat frames: such cells set ``max_identical_frames`` above 0
or turn the check off with ``-1``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import msgspec

__all__ = ["FrameGuard", "FrameGuardSettings", "FrameVerdict"]


class FrameGuardSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<name>.frame_guard]``.

    Attributes:
        max_identical_frames: Repeats of the same pixels accepted in a row before
            the stream counts as frozen (0: any repeat is a freeze; -1: no check).
        drop_gap_periods: A stamp gap longer than this many frame periods counts
            the frames missing in it as dropped.
    """

    max_identical_frames: int = 0
    drop_gap_periods: float = 1.5


@dataclass(frozen=True)
class FrameVerdict:
    """What the guard made of one frame.

    Attributes:
        ok: Use the frame.
        problem: Why not (``stamp went back``, ``stamp repeated``, ``frozen``), or "".
        dropped: Frames missing before this one (from the stamp gap).
    """

    ok: bool
    problem: str = ""
    dropped: int = 0


@dataclass
class FrameGuard:
    """The checks for one camera stream.

    Args:
        period_s: The camera's frame period (1 / fps).
        settings: Thresholds.
    """

    period_s: float
    settings: FrameGuardSettings = field(default_factory=FrameGuardSettings)
    last_stamp_ns: int | None = None
    identical: int = 0
    #: Frames rejected, by problem.
    rejected: dict[str, int] = field(default_factory=dict)
    dropped: int = 0
    _last_data: bytes | None = None

    def check(self, stamp_ns: int, data: bytes) -> FrameVerdict:
        """Judge the frame stamped ``stamp_ns`` (ns) with pixel bytes ``data``."""
        last = self.last_stamp_ns
        if last is not None and stamp_ns < last:
            return self._reject("stamp went back", f" {(last - stamp_ns) / 1e9:.3f} s")
        if last is not None and stamp_ns == last:
            return self._reject("stamp repeated")
        limit = self.settings.max_identical_frames
        if limit >= 0 and self._last_data is not None and data == self._last_data:
            self.identical += 1
            if self.identical > limit:
                # The stamp advances (a stuck buffer re-sent), but the view is old.
                self.last_stamp_ns = stamp_ns
                return self._reject("frozen")
        else:
            self.identical = 0
        dropped = 0
        if last is not None and self.period_s > 0:
            gap_s = (stamp_ns - last) / 1e9
            if gap_s > self.settings.drop_gap_periods * self.period_s:
                dropped = max(round(gap_s / self.period_s) - 1, 1)
                self.dropped += dropped
        self.last_stamp_ns = stamp_ns
        self._last_data = data
        return FrameVerdict(ok=True, dropped=dropped)

    def _reject(self, kind: str, detail: str = "") -> FrameVerdict:
        self.rejected[kind] = self.rejected.get(kind, 0) + 1
        return FrameVerdict(ok=False, problem=kind + detail)

    @property
    def total_rejected(self) -> int:
        """Frames rejected so far."""
        return sum(self.rejected.values())
