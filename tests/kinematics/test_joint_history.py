"""kinematics.JointHistory: the joints at a frame's stamp, never across a gap."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from kinematics import JointHistory

MS = 1_000_000


def _history(stamps_ms: list[int]) -> JointHistory:
    h = JointHistory(max_gap_s=0.05)
    for t in stamps_ms:
        h.add(t * MS, np.array([t / 1000.0, -t / 1000.0]))
    return h


def test_between_states_it_interpolates_and_past_the_newest_it_extrapolates() -> None:
    h = _history([0, 8, 16])
    assert h.at(4 * MS) == pytest.approx([0.004, -0.004])
    assert h.at(16 * MS + 10 * MS) == pytest.approx([0.026, -0.026])  # a frame before its joints
    assert h.at(0) == pytest.approx([0.0, 0.0])


def test_no_angles_beyond_the_gap_or_across_a_dropped_stream() -> None:
    h = _history([0, 8, 300, 308])
    assert h.at(16 * MS + 51 * MS) is None  # past the newest of the first run
    assert h.at(150 * MS) is None  # between 8 and 300 ms: the stream dropped
    assert h.at(-51 * MS) is None  # before the oldest
    assert h.at(400 * MS) is None
    assert JointHistory(0.05).at(0) is None
    with pytest.raises(ValueError, match="max_gap_s"):
        JointHistory(0.0)


def test_a_late_state_is_not_kept_and_the_window_is_bounded() -> None:
    h = JointHistory(0.05, maxlen=3)
    assert h.add(10 * MS, np.zeros(2)) and not h.add(5 * MS, np.ones(2))
    for t in (20, 30, 40):
        h.add(t * MS, np.full(2, t / 1000.0))
    assert len(h) == 3 and h.newest()[0] == 40 * MS  # type: ignore[index]
    assert h.at(15 * MS) == pytest.approx([0.02, 0.02])  # the 10 ms state is gone: the oldest held


@given(st.lists(st.integers(1, 40), min_size=2, max_size=30), st.floats(0.0, 1.0))
def test_an_interpolated_state_lies_between_its_neighbours(steps: list[int], w: float) -> None:
    stamps = np.cumsum(steps).tolist()
    h = JointHistory(0.05)
    rng = np.random.default_rng(len(stamps))
    qs = rng.normal(size=(len(stamps), 3))
    for t, q in zip(stamps, qs, strict=True):
        h.add(int(t) * MS, q)
    k = len(stamps) // 2
    t = int((stamps[k - 1] + w * (stamps[k] - stamps[k - 1])) * MS)
    q = h.at(t)
    assert q is not None
    lo, hi = np.minimum(qs[k - 1], qs[k]), np.maximum(qs[k - 1], qs[k])
    assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)
