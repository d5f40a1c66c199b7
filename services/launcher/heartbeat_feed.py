"""The launcher's own bus session: heartbeats in, nothing out.

Opened on a thread of its own so that neither a slow router nor an absent one holds
up the launcher: a session that cannot open is retried until the launcher stops,
and the launcher supervises processes only until it is up. In a secured cell it
joins as the ``operator`` identity (which may subscribe to everything); without the
operator's certificate on this host it does not join at all (one logged line).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

from bus import BusError, ConfigError, ZenohBus
from bus.messages import Heartbeat
from services.cellconfig import CellConfig, HostConfig

__all__ = ["HeartbeatFeed"]

#: Heartbeats of processes other than the watched children kept between two drains.
#: They only say that the bus works, by their receive times: all of them normally
#: (a few dozen between two polls), the latest this many in a flood.
_OTHERS_KEPT = 256


class HeartbeatFeed:
    """Receives ``health/*`` of a cell on one host's bus, for :meth:`drain`.

    Args:
        cell: The cell.
        host: The host whose bus to join (its router, or the cell's ``[bus]``).
        log: The launcher's logger.
        retry_s: Wait between attempts to open the session.
    """

    def __init__(
        self, cell: CellConfig, host: HostConfig, log: logging.Logger, retry_s: float = 2.0
    ) -> None:
        self._cell = cell
        self._host = host
        self._log = log
        self._retry_s = retry_s
        self._lock = threading.Lock()
        self._wanted: frozenset[tuple[str, int]] = frozenset()
        self._latest: dict[tuple[str, int], tuple[Heartbeat, int]] = {}
        self._others: deque[tuple[Heartbeat, int]] = deque(maxlen=_OTHERS_KEPT)
        self._closed = threading.Event()
        self._bus: ZenohBus | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Open the session in the background."""
        self._thread = threading.Thread(target=self._open, name="heartbeat-feed", daemon=True)
        self._thread.start()

    @property
    def connected(self) -> bool:
        """The session is open and subscribed."""
        return self._bus is not None

    def want(self, keys: frozenset[tuple[str, int]]) -> None:
        """Keep the heartbeats of these (instance, pid) pairs (the watched children)."""
        self._wanted = keys

    def _on_beat(self, _key: str, hb: Heartbeat) -> None:
        received_ns = time.monotonic_ns()
        key = (hb.service, hb.pid)
        with self._lock:
            # A flood under made-up names or pids costs bounded memory and never
            # pushes out a watched child's heartbeat.
            if key in self._wanted:
                self._latest[key] = (hb, received_ns)
            else:
                self._others.append((hb, received_ns))

    def drain(self) -> list[tuple[Heartbeat, int]]:
        """Since the last drain: the latest heartbeat of each wanted (instance, pid) and
        the others' (the latest :data:`_OTHERS_KEPT`), with the ``time.monotonic_ns()``
        each was received at, oldest first."""
        with self._lock:
            got, self._latest = [*self._latest.values(), *self._others], {}
            self._others.clear()
        return sorted(got, key=lambda item: item[1])

    def _open(self) -> None:
        try:
            config = self._cell.bus_for(self._host)
        except ConfigError as exc:
            self._log.warning(
                "hung services are not detected on %s: the launcher cannot join the "
                "secured bus (%s); it restarts services that exit only",
                self._host.name,
                exc,
            )
            return
        failed = False
        while not self._closed.is_set():
            try:
                bus = ZenohBus(config, self._cell.cell.id, logger=self._log)
            except BusError as exc:
                if not failed:
                    self._log.warning(
                        "launcher cannot join the bus yet (%s); retrying every %.0f s, "
                        "hung services are not detected until it does",
                        exc,
                        self._retry_s,
                    )
                    failed = True
                self._closed.wait(self._retry_s)
                continue
            bus.subscribe(bus.key("health/*"), Heartbeat, self._on_beat)
            with self._lock:
                keep = not self._closed.is_set()
                if keep:
                    self._bus = bus
            if not keep:
                bus.close()  # the launcher stopped while it was opening
            else:  # from here on a hung service is found (tests wait for this line)
                joined = "launcher joined the bus; " if failed else ""
                self._log.info(f"{joined}watching heartbeats on {self._host.name}")
            return

    def close(self, timeout_s: float) -> None:
        """Close the session, waiting at most ``timeout_s`` (a stuck close is left to the
        process's exit and logged)."""
        self._closed.set()
        with self._lock:
            bus, self._bus = self._bus, None
        if bus is None:
            return
        closer = threading.Thread(target=bus.close, name="heartbeat-feed-close", daemon=True)
        closer.start()
        closer.join(timeout_s)
        if closer.is_alive():
            self._log.warning("the launcher's bus session did not close within %.1f s", timeout_s)
