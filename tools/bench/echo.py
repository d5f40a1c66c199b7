"""The far end of the bus benchmark: echoes pings through the project's bus and raw zenoh.

Run as its own OS process: ``python -m tools.bench.echo --listen tcp/127.0.0.1:PORT``
(a peer), ``--connect ENDPOINT`` (a client of a router) or ``--peer ENDPOINT`` (a peer
that joins through the router and then talks to the other peers directly, as cell
services do by default).
"""

from __future__ import annotations

import argparse
import signal
import threading

import zenoh

from bus import BusConfig, ZenohBus
from bus.messages import BenchPing

__all__ = ["BENCH_CELL", "main"]

BENCH_CELL = "bench"


def main(argv: list[str] | None = None) -> int:
    """Echo typed ``bench/ping`` -> ``bench/pong`` and raw ``bench/raw_ping`` -> ``raw_pong``."""
    parser = argparse.ArgumentParser(prog="python -m tools.bench.echo")
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--listen", help="be a peer listening here")
    where.add_argument("--connect", help="be a client of the router here")
    where.add_argument("--peer", help="be a peer joining through the router here")
    args = parser.parse_args(argv)
    if args.listen:
        config = BusConfig(mode="peer", connect=(), listen=(args.listen,))
    elif args.peer:
        config = BusConfig(mode="peer", connect=(args.peer,))
    else:
        config = BusConfig(mode="client", connect=(args.connect,), listen=())
    bus = ZenohBus(config, BENCH_CELL)
    pong_key = bus.key("bench/pong")

    # The project's path: decode + validate, then encode + publish.
    bus.subscribe(bus.key("bench/ping"), BenchPing, lambda _k, m: bus.publish(pong_key, m))

    raw_pub = bus.session.declare_publisher(
        bus.key("bench/raw_pong"), express=True, priority=zenoh.Priority.REAL_TIME
    )
    raw_sub = bus.session.declare_subscriber(
        bus.key("bench/raw_ping"), lambda s: raw_pub.put(s.payload)
    )
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    print("ready", flush=True)
    stop.wait()
    raw_sub.undeclare()
    raw_pub.undeclare()
    bus.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
