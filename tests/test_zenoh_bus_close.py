"""Closing a ZenohBus while another thread publishes: the publisher gets a BusError,
close() never fails (zenoh's objects raised "Already borrowed" before)."""

from __future__ import annotations

import threading
import time

from bus import BusConfig, BusError, ZenohBus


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
