"""One node run outside a launcher (``hricell record``, ``replay``, ``camera``,
``calibrate``): the bus from ``--config``/``--host`` (or ``--cell``/``--connect``), the
node of a kind on it, stopped by Ctrl-C or SIGTERM."""

from __future__ import annotations

import argparse
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from bus import DEFAULT_ROUTER_ENDPOINT, BusConfig, ZenohBus
from configs import resolve
from services.registry import node_class_for
from services.runtime import Node, ServiceContext, install_stop_handlers, setup_logging

__all__ = ["add_bus_args", "bus_from_args", "run_standalone", "standalone_node"]


def add_bus_args(
    p: argparse.ArgumentParser,
    cell_default: str | None = "cell1",
    cell_help: str = "cell id when no --config is given",
) -> None:
    """``--config``, ``--host``, ``--cell``, ``--connect``: which bus to join (a command
    whose ``--cell`` means more gives its own default and help)."""
    p.add_argument("--config", type=resolve, help="cell config; the bus and cell id come from it")
    p.add_argument("--host", help="host of the config whose bus to join (default: the first)")
    p.add_argument("--cell", default=cell_default, help=cell_help)
    p.add_argument(
        "--connect",
        nargs="*",
        default=[DEFAULT_ROUTER_ENDPOINT],
        help="endpoints to connect to when no --config is given",
    )


def bus_from_args(args: argparse.Namespace) -> tuple[BusConfig, str, str]:
    """(bus config, cell id, host name) from :func:`add_bus_args`' arguments."""
    if args.config:
        from services.cellconfig import load_cell_config

        cell = load_cell_config(args.config)
        host = cell.host(args.host) if args.host else cell.hosts[0]
        return cell.bus_for(host), cell.cell.id, host.name
    return BusConfig(connect=tuple(args.connect)), args.cell, "local"


@contextmanager
def standalone_node(
    kind: str, settings: Any, args: argparse.Namespace
) -> Iterator[tuple[Node, threading.Event]]:
    """The node of ``kind`` on the bus of ``args`` and the event that stops it (set by
    SIGINT/SIGTERM); the bus closes when the block ends."""
    bus_config, cell_id, host = bus_from_args(args)
    logger = setup_logging(kind, host)
    bus = ZenohBus(bus_config, cell_id, logger=logger)
    stop = threading.Event()
    install_stop_handlers(stop)
    try:
        ctx = ServiceContext(
            cell_id=cell_id, instance=kind, kind=kind, host=host, settings=settings, logger=logger
        )
        yield node_class_for(kind)(ctx, bus), stop
    finally:
        stop.set()
        bus.close()


def run_standalone(
    kind: str, settings: Any, args: argparse.Namespace, duration_s: float | None
) -> int:
    """Run a node of ``kind`` until stopped, or for ``duration_s``; the exit code."""
    with standalone_node(kind, settings, args) as (node, stop):
        if duration_s is not None:
            timer = threading.Timer(duration_s, stop.set)
            timer.daemon = True
            timer.start()
        node.run(stop)
    return 0
