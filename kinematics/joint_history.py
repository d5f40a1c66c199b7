"""Joint angles over the last moments: the joints at a sensor frame's stamp.

A camera frame and the joint state it should be paired with are stamped by different
clocks of the same cell and arrive in either order. A consumer that pairs a frame with
the *newest* joint state pairs it with where the arm is now, not where it was at the
exposure: on a moving arm the two differ by the arm's speed times the frame's age
(centimetres at the demo's 1 m/s and 20-60 ms). :class:`JointHistory` keeps a bounded
window of joint states and gives the angles at any stamp in it.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import NDArray

__all__ = ["JointHistory"]

Array = NDArray[np.float64]


class JointHistory:
    """The last ``maxlen`` joint states, in stamp order.

    Args:
        max_gap_s: Longest bridged interval: a stamp further than this from the
            nearest state (or between two states further apart than twice this) has no
            angles (a dropped stream must not be bridged).
        maxlen: States kept (512 is 4 s at 125 Hz).
    """

    def __init__(self, max_gap_s: float, maxlen: int = 512) -> None:
        if not max_gap_s > 0.0:
            raise ValueError(f"max_gap_s = {max_gap_s}, must be > 0")
        self.max_gap_ns = int(max_gap_s * 1e9)
        self._states: deque[tuple[int, Array]] = deque(maxlen=maxlen)

    def __len__(self) -> int:
        return len(self._states)

    def add(self, stamp_ns: int, q: Array) -> bool:
        """Keep one joint state; False (not kept) for one older than the newest kept (late
        and superseded: the window stays sorted)."""
        if self._states and stamp_ns < self._states[-1][0]:
            return False
        self._states.append((stamp_ns, q))
        return True

    def newest(self) -> tuple[int, Array] | None:
        """The newest state as ``(stamp_ns, q)``, or None before the first."""
        return self._states[-1] if self._states else None

    def at(self, stamp_ns: int) -> Array | None:
        """The joints at ``stamp_ns`` (rad): interpolated between the two states around it,
        extrapolated from the last two past the newest by at most ``max_gap_s`` (a frame
        that arrived before its joint state), the oldest held at most ``max_gap_s``
        before it; None otherwise."""
        states = self._states
        if not states:
            return None
        gap = self.max_gap_ns
        last_t, last_q = states[-1]
        if stamp_ns >= last_t:
            if stamp_ns - last_t > gap:
                return None
            if len(states) < 2:
                return last_q
            prev_t, prev_q = states[-2]
            rate = (last_q - prev_q) / max(last_t - prev_t, 1)
            ahead: Array = last_q + rate * (stamp_ns - last_t)
            return ahead
        for k in range(len(states) - 1, 0, -1):  # frames are recent: search from the end
            t1, q1 = states[k]
            t0, q0 = states[k - 1]
            if t0 <= stamp_ns <= t1:
                if t1 - t0 > 2 * gap:
                    return None
                w = (stamp_ns - t0) / max(t1 - t0, 1)
                q: Array = q0 * (1 - w) + q1 * w
                return q
        first_t, first_q = states[0]
        return first_q if first_t - stamp_ns <= gap else None
