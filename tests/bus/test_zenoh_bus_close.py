"""Closing a ZenohBus while another thread publishes: the publisher gets a BusError,
close() never fails (zenoh's objects raised "Already borrowed" before)."""

from __future__ import annotations

import threading
import time

from bus import BusConfig, BusError, Subscription, ZenohBus


def test_close_while_another_thread_publishes() -> None:
    for _ in range(10):
        bus = ZenohBus(BusConfig(mode="peer", connect=()), "r")
        errors: list[str] = []

        def publish(b: ZenohBus = bus, errors: list[str] = errors) -> None:
            while True:
                try:
                    b.publish_raw("hricell/r/x", b"abc", "application/octet-stream")
                except BusError:
                    return
                except Exception as exc:  # the bug being tested for
                    errors.append(repr(exc))
                    return

        thread = threading.Thread(target=publish)
        thread.start()
        time.sleep(0.02)
        bus.close()
        thread.join(5)
        assert not thread.is_alive()
        assert errors == []


def test_a_subscription_closed_from_two_threads_at_once_is_undeclared_once() -> None:
    # As a command does: it stops its node (whose loop closes its subscriptions as it
    # ends) and closes the bus (which closes them too) at the same moment, while
    # samples still arrive.
    for _ in range(30):
        bus = ZenohBus(BusConfig(mode="peer", connect=()), "r")
        got = threading.Event()
        sub = bus.subscribe_raw("hricell/r/x", lambda _s, got=got: got.set())
        bus.publish_raw("hricell/r/x", b"abc", "application/octet-stream")
        got.wait(2)
        errors: list[str] = []
        start = threading.Barrier(2)

        def close_it(
            sub: Subscription = sub,
            errors: list[str] = errors,
            start: threading.Barrier = start,
        ) -> None:
            start.wait()
            try:
                sub.close()
            except Exception as exc:  # the bug being tested for
                errors.append(repr(exc))

        thread = threading.Thread(target=close_it)
        thread.start()
        start.wait()
        try:
            sub.close()
        except Exception as exc:
            errors.append(repr(exc))
        thread.join(5)
        bus.close()
        assert not thread.is_alive()
        assert errors == []
