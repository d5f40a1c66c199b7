"""``hricell bench bus``: 1 KiB round trip between two processes, project bus vs raw zenoh."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable

import zenoh

from bus import BusConfig, Codec, ZenohBus
from bus.messages import BenchPing
from tools.bench.echo import BENCH_CELL
from tools.bench.framework import BenchOptions, BenchReport, Goal, Metric, percentile

__all__ = ["free_tcp_port", "measure", "run"]

MESSAGE_BYTES = 1024


def free_tcp_port() -> int:
    """A TCP port on loopback that is free right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _ping_payload(codec: Codec) -> bytes:
    """Payload size that makes the encoded ping about MESSAGE_BYTES."""
    probe = BenchPing(stamp_ns=time.time_ns(), seq=10**6, payload=b"")
    overhead = len(codec.encode(probe))
    # base64 expands 3 -> 4 bytes.
    return os.urandom((MESSAGE_BYTES - overhead) * 3 // 4)


def measure(
    send: Callable[[int], None], got: threading.Event, n: int, period_s: float = 0.0
) -> list[float]:
    """``n`` times: ``send(i)``, then wait for ``got``; the times between, µs. With
    ``period_s``, one send per period (a sensor's rate) instead of back to back."""
    rtts: list[float] = []
    next_t = time.perf_counter()
    for i in range(n):
        got.clear()
        t0 = time.perf_counter_ns()
        send(i)
        if not got.wait(2.0):
            raise RuntimeError(f"no answer to message {i} within 2 s")
        rtts.append((time.perf_counter_ns() - t0) / 1e3)
        if period_s:
            next_t += period_s
            time.sleep(max(0.0, next_t - time.perf_counter()))
    return rtts


def run(report: BenchReport, opts: BenchOptions) -> None:
    """Measure both paths in interleaved blocks and add the bus metrics to ``report``."""
    quick = opts.quick
    n_total = 2_000 if quick else 20_000
    blocks = 10
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    echo = subprocess.Popen(
        [sys.executable, "-m", "tools.bench.echo", "--listen", endpoint],
        stdout=subprocess.PIPE,
    )
    try:
        assert echo.stdout is not None
        if echo.stdout.readline().strip() != b"ready":
            raise RuntimeError("bench echo process did not start")
        bus = ZenohBus(BusConfig(mode="peer", connect=(endpoint,), listen=()), BENCH_CELL)
        try:
            payload = _ping_payload(bus.codec)
            got_typed = threading.Event()
            got_raw = threading.Event()
            bus.subscribe(bus.key("bench/pong"), BenchPing, lambda _k, _m: got_typed.set())
            raw_sub = bus.session.declare_subscriber(
                bus.key("bench/raw_pong"), lambda _s: got_raw.set()
            )
            ping_key = bus.key("bench/ping")
            raw_pub = bus.session.declare_publisher(
                bus.key("bench/raw_ping"), express=True, priority=zenoh.Priority.REAL_TIME
            )
            # The raw path sends as many bytes as the typed path's encoded ping.
            typed_size = len(bus.codec.encode(BenchPing(stamp_ns=1, seq=1, payload=payload)))
            raw_payload = os.urandom(typed_size)

            def send_typed(i: int) -> None:
                bus.publish(ping_key, BenchPing(stamp_ns=time.time_ns(), seq=i, payload=payload))

            def send_raw(i: int) -> None:
                raw_pub.put(raw_payload)

            # Warm up both paths (routes, publishers, decoders).
            time.sleep(0.5)
            measure(send_typed, got_typed, 200)
            measure(send_raw, got_raw, 200)
            typed: list[float] = []
            raw: list[float] = []
            for _ in range(blocks):  # interleave so drift in machine load hits both alike
                typed += measure(send_typed, got_typed, n_total // blocks)
                raw += measure(send_raw, got_raw, n_total // blocks)
            raw_sub.undeclare()
            raw_pub.undeclare()
        finally:
            bus.close()
    finally:
        echo.terminate()
        echo.wait(timeout=10)
    typed.sort()
    raw.sort()
    p50, p99 = percentile(typed, 0.5), percentile(typed, 0.99)
    r50, r99 = percentile(raw, 0.5), percentile(raw, 0.99)
    note = f"{len(typed)} round trips of {MESSAGE_BYTES} B each way"
    report.add(
        Metric("bus.rtt_p50_us", p50, "us", note=note + "; baseline raw zenoh", baseline=r50)
    )
    report.add(Metric("bus.rtt_p99_us", p99, "us", baseline=r99))
    report.add(Metric("bus.raw_rtt_p50_us", r50, "us", note="raw zenoh, same processes"))
    report.add(Metric("bus.raw_rtt_p99_us", r99, "us"))
    report.add(
        Metric(
            "bus.overhead_ratio", p50 / r50, "ratio", goal=Goal(1.3), note="project p50 / raw p50"
        )
    )
