"""Pure cores of the runtime: restart backoff, the drop-oldest inbox, reject counting."""

from __future__ import annotations

import logging
import threading

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bus import RejectCounter
from services.cellconfig import RestartPolicy
from services.launcher import RestartTracker
from services.runtime import Inbox
from services.runtime.inbox import MAX_LANES_PER_KEY


def test_backoff_grows_caps_and_resets() -> None:
    t = RestartTracker(
        RestartPolicy(backoff_initial_s=0.5, backoff_factor=2, backoff_max_s=3, reset_after_s=10)
    )
    delays = [t.on_exit(-9, ran_for_s=1.0).delay_s for _ in range(5)]
    assert delays == [0.5, 1.0, 2.0, 3.0, 3.0]
    assert t.on_exit(1, ran_for_s=20.0).delay_s == 0.5  # ran long enough: reset
    assert t.restarts == 6


def test_policies() -> None:
    assert not RestartTracker(RestartPolicy(policy="never")).on_exit(-9, 1).restart
    on_failure = RestartTracker(RestartPolicy(policy="on-failure"))
    assert not on_failure.on_exit(0, 1).restart
    assert not on_failure.on_exit(2, 1).restart  # a config error is not fixed by restarting
    assert on_failure.on_exit(-9, 1).restart
    assert RestartTracker(RestartPolicy(policy="always")).on_exit(0, 1).restart


def test_inbox_drops_oldest_per_key_and_keeps_arrival_order() -> None:
    box = Inbox(depth=2)
    for i in range(5):
        box.put("flood", i)
    box.put("quiet", "q")
    assert box.dropped() == {"flood": 3}
    assert [box.get(0) for _ in range(3)] == [("flood", 3), ("flood", 4), ("quiet", "q")]
    assert box.get(0.01) is None


def test_inbox_keeps_only_the_newest_of_a_key_given_depth_one() -> None:
    # A tracker's camera key: a busy tracker starts on the newest frame, not a backlog.
    box = Inbox(depth=4, depths={"camera/front/depth": 1})
    for i in range(3):
        box.put("camera/front/depth", i)
        box.put("robot/joint_state", i)
    assert box.dropped() == {"camera/front/depth": 2}
    assert [box.get(0) for _ in range(4)] == [
        ("robot/joint_state", 0),
        ("robot/joint_state", 1),
        ("camera/front/depth", 2),
        ("robot/joint_state", 2),
    ]
    with pytest.raises(ValueError, match="depth of k = 0, must be >= 1"):
        Inbox(depth=4, depths={"k": 0})


def test_inbox_lanes_of_a_key_never_push_each_other_out() -> None:
    box = Inbox(depth=2)
    box.put("skel", "cam1 @ t0", lane="cam1")
    for i in range(5):  # a burst from one source
        box.put("skel", f"cam0 @ t{i}", lane="cam0")
    box.put("skel", "unnamed")
    assert box.dropped() == {"skel [cam0]": 3}
    # Delivered under the key itself, in arrival order across the lanes.
    assert [box.get(0) for _ in range(4)] == [
        ("skel", "cam1 @ t0"),
        ("skel", "cam0 @ t3"),
        ("skel", "cam0 @ t4"),
        ("skel", "unnamed"),
    ]


def test_inbox_lanes_past_the_limit_share_the_keys_queue() -> None:
    box = Inbox(depth=1)
    for i in range(MAX_LANES_PER_KEY + 5):  # a sender inventing sources
        box.put("skel", i, lane=f"s{i}")
    box.put("other", "o", lane="s0")  # the limit is per key
    assert len(box) == MAX_LANES_PER_KEY + 1 + 1
    assert box.dropped() == {"skel": 4}
    assert box.get(0) == ("skel", 0)


def test_inbox_wakes_a_waiting_reader() -> None:
    box = Inbox(depth=1)
    threading.Timer(0.05, box.put, ("k", 1)).start()
    assert box.get(5.0) == ("k", 1)


@given(
    st.lists(st.tuples(st.sampled_from("abc"), st.integers()), max_size=60),
    st.integers(min_value=1, max_value=5),
)
def test_inbox_bounded_and_counts_every_drop(items: list[tuple[str, int]], depth: int) -> None:
    box = Inbox(depth)
    for i, (k, v) in enumerate(items):  # "c" in three lanes
        box.put(k, (i, k), lane=str(v % 3) if k == "c" else "")
    assert len(box) <= 5 * depth
    assert len(box) + sum(box.dropped().values()) == len(items)
    got = [box.get(0) for _ in range(len(box))]
    assert all(g is not None and g[0] == g[1][1] for g in got)  # under its own key
    order = [g[1][0] for g in got if g is not None]
    assert order == sorted(order)  # in arrival order


def test_reject_counter_logs_once_per_interval(caplog: pytest.LogCaptureFixture) -> None:
    now = [0.0]
    counter = RejectCounter(logging.getLogger("t"), log_interval_s=1.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING):
        for _ in range(100):
            counter.reject("k1", "bad")
        counter.reject("k2", "worse")
        now[0] = 1.5
        counter.reject("k1", "bad again")
    assert counter.counts() == {"k1": 101, "k2": 1}
    assert counter.last_reason("k1") == "bad again"
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 3
    assert "+99 more" in lines[2]


def test_inbox_forgets_the_keys_it_has_emptied() -> None:
    """Keys are the senders' (commands/* takes any chunk): an emptied queue was kept for
    each key ever seen, and every get() scanned them all. Lanes keep their queues."""
    box = Inbox(4)
    for i in range(10_000):
        box.put(f"commands/k{i}", i)
        assert box.get(0) == (f"commands/k{i}", i)
    box.put("skeletons", "a", lane="tracker")
    assert box.get(0) == ("skeletons", "a")
    assert list(box._queues) == ["skeletons [tracker]"]


def test_reject_counter_stays_small_whatever_the_keys(caplog: pytest.LogCaptureFixture) -> None:
    """Every heartbeat carries the counts: 120 rejections on distinct 10,000-character
    keys made one of 1.2 MB, which receivers refuse (1 MiB), and the launcher stops a
    service whose heartbeats it does not receive. Long keys are counted under their
    beginning, keys past MAX_KEYS together."""
    from bus.rejects import MAX_KEY_CHARS, MAX_KEYS, MAX_REASON_CHARS, OTHER_KEYS

    counter = RejectCounter(logging.getLogger("t"))
    with caplog.at_level(logging.WARNING):
        for i in range(3 * MAX_KEYS):
            counter.reject(f"hricell/c/health/K{i}" + "x" * 1_000, "bad")
    counts = counter.counts()
    assert len(counts) == MAX_KEYS + 1 and counts[OTHER_KEYS] == 2 * MAX_KEYS
    assert sum(counts.values()) == counter.total() == 3 * MAX_KEYS
    assert max(len(k) for k in counts) < MAX_KEY_CHARS + 30
    assert "(1019 characters)" in next(iter(counts))
    assert counter.last_reason("hricell/c/health/K0" + "x" * 1_000) == "bad"
    assert max(len(r.getMessage()) for r in caplog.records) < MAX_KEY_CHARS + 100
    assert len(caplog.records) == MAX_KEYS + 1  # the rest within a second, under OTHER_KEYS
    counter.reject("k", "sender 'é" + "x" * 10_000 + "' must be lower-case")  # quotes a key
    assert len(counter.last_reason("k") or "") < MAX_REASON_CHARS + 30
