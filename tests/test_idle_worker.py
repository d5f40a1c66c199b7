"""The idle worker: work kicked by a node runs on its own, lower-priority thread, and
``wait`` hands back both completion and errors."""

from __future__ import annotations

import os
import sys
import threading
import time

import pytest

from services.runtime import IdleWorker


def test_wait_returns_once_every_kick_has_run() -> None:
    done: list[int] = []
    gate = threading.Event()

    def work() -> None:
        gate.wait(5)
        done.append(len(done))

    w = IdleWorker(work, "t", nice=0)
    try:
        w.kick()
        waiter = threading.Thread(target=w.wait)
        waiter.start()
        time.sleep(0.05)
        assert waiter.is_alive() and done == []  # still running the kick
        gate.set()
        waiter.join(5)
        assert not waiter.is_alive() and done == [0]
        w.kick()
        w.wait()
        assert done == [0, 1] and w.runs == 2
    finally:
        w.close()


def test_an_error_in_the_work_is_raised_by_wait_and_the_worker_goes_on() -> None:
    calls = []

    def work() -> None:
        calls.append(1)
        if len(calls) == 1:
            raise ValueError("bad hypothesis")

    w = IdleWorker(work, "t", nice=0)
    try:
        w.kick()
        with pytest.raises(ValueError, match="bad hypothesis"):
            w.wait()
        w.kick()
        w.wait()  # the error was handed over once
        assert len(calls) == 2
    finally:
        w.close()


def test_close_finishes_what_was_kicked() -> None:
    done = []
    w = IdleWorker(lambda: (time.sleep(0.05), done.append(1)), "t", nice=0)
    w.kick()
    w.close()
    assert done == [1]
    with pytest.raises(RuntimeError, match="after close"):
        w.kick()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice is Linux's")
def test_the_thread_runs_nicer_than_the_process() -> None:
    seen = []
    w = IdleWorker(lambda: seen.append(os.getpriority(os.PRIO_PROCESS, 0)), "t", nice=7)
    try:
        w.kick()
        w.wait()
        base = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        assert w.thread_nice == min(19, base + 7)
        assert seen == [w.thread_nice]  # the work ran at it
        # This thread (the node's) keeps its priority.
        assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == base
    finally:
        w.close()


def test_a_nice_value_out_of_range_is_refused() -> None:
    with pytest.raises(ValueError, match=r"nice = 25, must be in 0\.\.19"):
        IdleWorker(lambda: None, "t", nice=25)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SCHED_IDLE is Linux's")
def test_the_thread_can_run_under_sched_idle_and_the_callers_keep_their_policy() -> None:
    seen = []
    w = IdleWorker(lambda: seen.append(os.sched_getscheduler(0)), "t", nice=0, sched_idle=True)
    try:
        w.kick()
        w.wait()
        assert w.thread_sched_idle and w.thread_nice is None  # nice 0: left alone
        assert seen == [os.SCHED_IDLE]
        assert os.sched_getscheduler(threading.get_native_id()) == os.SCHED_OTHER
    finally:
        w.close()
