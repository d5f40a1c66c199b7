"""Running one service as its own OS process: ``hricell run SERVICE``."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import FrameType

from bus import BusConfig, HricellError, ZenohBus
from kinematics.jit import interpret_kernels
from services.cellconfig import CellConfig, HostConfig, load_cell_config
from services.registry import kind as registry_kind
from services.registry import node_class_for
from services.runtime.kernel_cache import preload_cached_kernels
from services.runtime.logs import setup_logging
from services.runtime.node import Node, ServiceContext

__all__ = [
    "die_with_launcher",
    "install_stop_handlers",
    "launcher_pid",
    "resolve_host",
    "run_module_main",
    "run_service",
]


def install_stop_handlers(stop: threading.Event, hurry: threading.Event | None = None) -> None:
    """Set ``stop`` on SIGINT, SIGTERM and SIGHUP (its terminal closed).

    A second signal exits at once, unless ``hurry`` is given: a launcher then must
    not leave its children behind half-stopped, so the second signal sets ``hurry``
    (stop the children now, without their grace time) and the launcher exits once
    they are gone.
    """

    # The handler runs in the main thread between two of its bytecodes, perhaps while
    # that thread holds the lock of ``stop`` (inside ``stop.wait``): ``Event.set`` there
    # would wait for ever on it. So the handler only writes a byte, and a thread of its
    # own sets the events.
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    signals = [0]

    def relay() -> None:
        seen = 0
        while os.read(read_fd, 1):
            seen += 1
            if seen > 1 and hurry is not None:
                hurry.set()
            stop.set()

    threading.Thread(target=relay, name="stop-signals", daemon=True).start()

    def handler(signum: int, frame: FrameType | None) -> None:
        signals[0] += 1
        if signals[0] > 1 and hurry is None:
            sys.exit(128 + signum)
        try:
            os.write(write_fd, b"\0")
        except BlockingIOError:
            pass  # the pipe is full: the relay has many signals to read already

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, handler)


def launcher_pid(environ: Mapping[str, str]) -> int | None:
    """The pid of the launcher that started this process (``HRICELL_LAUNCHER_PID``, set
    by it in its children's environment); None when started by hand."""
    pid = environ.get("HRICELL_LAUNCHER_PID", "")
    return int(pid) if pid.isdigit() else None


#: ``prctl`` option: the signal this process gets when its parent thread ends.
_PR_SET_PDEATHSIG = 1


def die_with_launcher(launcher_pid: int | None) -> bool:
    """Ask the kernel for SIGTERM when the launcher that started this process ends
    (Linux ``PR_SET_PDEATHSIG``), so a launcher killed outright leaves no service
    running unsupervised; False if the launcher is gone already (the caller exits).

    Args:
        launcher_pid: The launcher's pid (``HRICELL_LAUNCHER_PID``, set by it for
            its children); None: started by hand, nothing to die with.
    """
    if launcher_pid is None:
        return True
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the launcher's stop still reaches it
        return True
    # Set after the fork: a launcher that died before it is not signalled for.
    return os.getppid() == launcher_pid


def resolve_host(cell: CellConfig, instance: str, host: str | None) -> HostConfig:
    """The host a service runs on: the one named, else the one listing it."""
    if host is not None:
        return cell.host(host)
    return cell.host_of(instance)


def bus_config_for(
    cell: CellConfig, kind: str, host: HostConfig, instance: str | None = None
) -> BusConfig:
    """The session a service of ``kind`` (instance ``instance``) opens on ``host``."""
    if registry_kind(kind).router:
        from services.runtime.router_session import router_bus_config

        return router_bus_config(cell, host)
    return cell.bus_for(host, instance) if instance is not None else cell.bus_for(host)


def build_node(cell: CellConfig, instance: str, host: HostConfig, bus: ZenohBus) -> Node:
    """Construct the node of ``instance`` on ``bus``."""
    svc = cell.service(instance)
    logger = logging.getLogger(f"hricell.{instance}")
    ctx = ServiceContext(
        cell_id=cell.cell.id,
        instance=instance,
        kind=svc.kind,
        host=host.name,
        settings=svc.settings,
        heartbeat_period_s=cell.launcher.heartbeat_period_s,
        queue_depth=cell.bus.queue_depth,
        config_dir=Path(cell.path).resolve().parent,
        logger=logger,
    )
    node: Node = node_class_for(svc.kind)(ctx, bus)
    return node


def run_service(
    config_path: str, instance: str, host_name: str | None = None, launcher_pid: int | None = None
) -> int:
    """Run ``instance`` from the cell config until SIGINT/SIGTERM (or its launcher
    ``launcher_pid``, if given, ends: :func:`die_with_launcher`).

    Returns:
        The process exit code: 0 on a clean stop, 2 on a config error, 1 if
        the service failed.
    """
    setup_logging(instance, host_name or "-")
    log = logging.getLogger(f"hricell.{instance}")
    if not die_with_launcher(launcher_pid):
        log.error("its launcher (pid %d) ended before it started; not starting", launcher_pid)
        return 1
    try:
        cell = load_cell_config(config_path, only=instance)
        host = resolve_host(cell, instance, host_name)
        setup_logging(instance, host.name)
        svc = cell.service(instance)
        bus = ZenohBus(bus_config_for(cell, svc.kind, host, instance), cell.cell.id, logger=log)
    except HricellError as exc:
        log.error("%s", exc)
        print(f"hricell run: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    install_stop_handlers(stop)
    try:
        node = build_node(cell, instance, host, bus)
    except HricellError as exc:
        # It cannot start (missing file, library or device): restarting will not help.
        log.error("cannot start: %s", exc)
        print(f"hricell run {instance}: {exc}", file=sys.stderr)
        bus.close()
        return 2
    except Exception:
        log.exception("service failed to start")
        bus.close()
        return 1
    if node.kernel_modules:
        t0 = time.monotonic()
        n = preload_cached_kernels(node.kernel_modules)
        log.info(f"loaded {n} cached kernels in {time.monotonic() - t0:.2f} s")
    try:
        log.info("started", extra={"kind": svc.kind})
        node.run(stop)
    except HricellError as exc:
        log.error("%s", exc)
        return 1
    except Exception:
        log.exception("service failed")
        return 1
    finally:
        bus.close()
    log.info("stopped")
    return 0


def run_module_main(kind: str, argv: Sequence[str] | None = None) -> int:
    """``python -m services.<kind> --config FILE [--name INSTANCE] [--host HOST]``: a
    service run by hand, outside the launcher (the instance defaults to the kind)."""
    parser = argparse.ArgumentParser(prog=f"python -m services.{kind}")
    parser.add_argument("--config", required=True)
    parser.add_argument("--name", default=kind, help="service instance name")
    parser.add_argument("--host")
    args = parser.parse_args(argv)
    if not registry_kind(kind).compiled:
        interpret_kernels()  # before the node's modules are imported
    return run_service(args.config, args.name, args.host)
