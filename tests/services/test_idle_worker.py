"""The idle worker: a node's job runs on its own, lower-priority thread; ``collect``
hands back its result or error, and never waits past its bound for a starved job."""

from __future__ import annotations

import os
import sys
import threading
import time

import pytest

from services.runtime import IdleWorker


def test_collect_returns_the_result_once_the_job_has_run() -> None:
    gate = threading.Event()
    w: IdleWorker[int] = IdleWorker("t", nice=0)
    try:
        assert w.collect(0.0) == (True, None)  # nothing submitted
        assert w.submit(lambda: (gate.wait(5), 7)[1])
        got: list[tuple[bool, int | None]] = []
        waiter = threading.Thread(target=lambda: got.append(w.collect(5.0)))
        waiter.start()
        time.sleep(0.05)
        assert waiter.is_alive() and got == []  # still running the job
        gate.set()
        waiter.join(5)
        assert got == [(True, 7)] and w.runs == 1
        assert w.submit(lambda: 8)
        assert w.collect(5.0) == (True, 8)
        assert w.collect(0.0) == (True, None)  # handed over once
    finally:
        w.close()


def test_an_error_in_the_job_is_raised_by_collect_and_the_worker_goes_on() -> None:
    def bad() -> int:
        raise ValueError("bad hypothesis")

    w: IdleWorker[int] = IdleWorker("t", nice=0)
    try:
        w.submit(bad)
        with pytest.raises(ValueError, match="bad hypothesis"):
            w.collect(5.0)
        w.submit(lambda: 1)
        assert w.collect(5.0) == (True, 1)  # the error was handed over once
    finally:
        w.close()


def test_a_job_that_does_not_end_in_time_is_abandoned_and_holds_nothing() -> None:
    gate = threading.Event()
    w: IdleWorker[int] = IdleWorker("t", nice=0)
    try:
        assert w.submit(lambda: (gate.wait(5), 1)[1])
        t0 = time.monotonic()
        assert w.collect(0.05) == (False, None)
        assert time.monotonic() - t0 < 4.0  # it returned at its bound, not at the job's end
        assert w.abandoned == 1 and w.busy
        assert not w.submit(lambda: 2)  # the thread is still taken: refused, not queued
        gate.set()
        deadline = time.monotonic() + 5
        while w.busy and time.monotonic() < deadline:
            time.sleep(0.01)
        assert w.collect(0.0) == (True, None)  # the abandoned result was dropped
        assert w.submit(lambda: 3) and w.collect(5.0) == (True, 3)
    finally:
        gate.set()
        w.close()


def test_close_is_bounded_when_the_job_never_ends() -> None:
    never = threading.Event()
    w: IdleWorker[bool] = IdleWorker("t", nice=0)
    w.submit(lambda: never.wait(30))
    time.sleep(0.02)
    t0 = time.monotonic()
    assert w.close(timeout_s=0.1) is False
    assert time.monotonic() - t0 < 5.0
    never.set()
    with pytest.raises(RuntimeError, match="after close"):
        w.submit(lambda: None)


def test_close_lets_a_running_job_end() -> None:
    done: list[int] = []

    def job() -> None:
        time.sleep(0.05)
        done.append(1)

    w: IdleWorker[None] = IdleWorker("t", nice=0)
    w.submit(job)
    time.sleep(0.01)
    assert w.close(timeout_s=5.0)
    assert done == [1]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice is Linux's")
def test_the_thread_runs_nicer_than_the_process() -> None:
    w: IdleWorker[int] = IdleWorker("t", nice=7)
    try:
        w.submit(lambda: os.getpriority(os.PRIO_PROCESS, 0))
        _, seen = w.collect(5.0)
        base = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        assert w.thread_nice == min(19, base + 7)
        assert seen == w.thread_nice  # the job ran at it
        # This thread (the node's) keeps its priority.
        assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == base
    finally:
        w.close()


def test_a_nice_value_out_of_range_is_refused() -> None:
    with pytest.raises(ValueError, match=r"nice = 25, must be in 0\.\.19"):
        IdleWorker("t", nice=25)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SCHED_IDLE is Linux's")
def test_the_thread_can_run_under_sched_idle_and_the_callers_keep_their_policy() -> None:
    w: IdleWorker[int] = IdleWorker("t", nice=0, sched_idle=True)
    try:
        w.submit(lambda: os.sched_getscheduler(0))
        _, seen = w.collect(5.0)
        assert w.thread_sched_idle and w.thread_nice is None  # nice 0: left alone
        assert seen == os.SCHED_IDLE
        assert os.sched_getscheduler(threading.get_native_id()) == os.SCHED_OTHER
    finally:
        w.close()
