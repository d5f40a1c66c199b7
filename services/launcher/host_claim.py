"""One instance of a cell per host: a lock the running launcher holds, and free router ports.

A second ``hricell launch`` (or ``hricell demo``) of a cell already running on this
machine would start a second router that cannot bind, and second services that join
the first router: two controllers on one joint-state key, two supervisors, two
recorders writing one file. So before anything starts (before the demo touches its
output folder), the launcher claims each of its hosts:

- an exclusive ``flock`` on ``<run dir>/<cell id>@<host>.lock``, holding the
  launcher's pid. The kernel drops the lock when the process ends, however it ends,
  so a lock file left behind by a killed launcher is not in the way;
- each ``tcp``/``tls`` endpoint the host's router listens on must be free: a port taken
  by another program or another cell's router is a start-up error, not a router
  restarted for ever.

The run dir is chosen by the command's ``main`` (:func:`default_run_dir`).
"""

from __future__ import annotations

import errno
import fcntl
import os
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from bus import HricellError
from services.cellconfig import CellConfig, HostConfig

__all__ = ["HostClaim", "HostTakenError", "claim_hosts", "default_run_dir"]


class HostTakenError(HricellError):
    """A host of the cell cannot be claimed: the cell runs there already, or a port its
    router must listen on is taken.

    Args:
        cell_id: The cell's id.
        host: The host's name.
        what: The lock file or the endpoint in the way.
        problem: What is wrong and what to do.
        holder: The pid of the launcher holding the lock, if known.
    """

    def __init__(
        self, cell_id: str, host: str, what: str, problem: str, holder: int | None = None
    ) -> None:
        self.cell_id = cell_id
        self.host = host
        self.what = what
        self.holder = holder
        super().__init__(f"{what}: {problem}")


def default_run_dir(environ: dict[str, str]) -> Path:
    """Where the launchers of this user keep their locks: ``$HRICELL_RUN_DIR``, else
    ``$XDG_RUNTIME_DIR/hricell``, else ``/tmp/hricell-<uid>``."""
    if environ.get("HRICELL_RUN_DIR"):
        return Path(environ["HRICELL_RUN_DIR"])
    if environ.get("XDG_RUNTIME_DIR"):
        return Path(environ["XDG_RUNTIME_DIR"]) / "hricell"
    return Path(f"/tmp/hricell-{os.getuid()}")


@dataclass
class HostClaim:
    """The locks of the claimed hosts; released by :meth:`release` or process exit."""

    files: list[IO[str]] = field(default_factory=list)

    def release(self) -> None:
        for f in self.files:
            f.close()  # closing the descriptor drops its flock
        self.files.clear()

    def __enter__(self) -> HostClaim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _lock(run_dir: Path, cell_id: str, host: str) -> IO[str]:
    run_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    path = run_dir / f"{cell_id}@{host}.lock"
    f = open(path, "a+")  # noqa: SIM115  (held for the launcher's life)
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        if exc.errno not in (errno.EAGAIN, errno.EACCES):
            f.close()
            raise HostTakenError(cell_id, host, str(path), f"cannot lock: {exc}") from None
        f.seek(0)
        text = f.read().strip()
        f.close()
        holder = int(text) if text.isdigit() else None
        by = f"launcher pid {holder}" if holder is not None else "another launcher"
        raise HostTakenError(
            cell_id,
            host,
            str(path),
            f"cell {cell_id!r} already runs on host {host!r} here ({by}); stop it first "
            f"(Ctrl-C in its terminal{f', or kill -INT {holder}' if holder else ''})",
            holder,
        ) from None
    f.seek(0)
    f.truncate()
    f.write(f"{os.getpid()}\n")
    f.flush()
    return f


def _check_free(cell_id: str, host: HostConfig, index: int) -> None:
    if host.router is None:
        return
    for j, endpoint in enumerate(host.router.listen):
        proto, _, addr = endpoint.partition("/")
        if proto not in ("tcp", "tls"):
            continue  # not probed: the router reports its own
        name, _, port = addr.rpartition(":")
        where = f"hosts[{index}].router.listen[{j}]"
        try:
            infos = socket.getaddrinfo(name.strip("[]"), int(port), type=socket.SOCK_STREAM)
        except (OSError, ValueError) as exc:
            raise HostTakenError(cell_id, host.name, where, f"{endpoint!r}: {exc}") from None
        family, _, _, _, sockaddr = infos[0]
        with socket.socket(family, socket.SOCK_STREAM) as s:
            # As the router binds it: a port in TIME_WAIT from a last run is free.
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(sockaddr)
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    problem = (
                        f"{endpoint} is in use by another process (another cell's router, "
                        "or this cell launched twice?); stop it or listen on another port"
                    )
                else:
                    problem = f"{endpoint} cannot be listened on here: {exc.strerror}"
                raise HostTakenError(cell_id, host.name, where, problem) from None


def claim_hosts(cell: CellConfig, hosts: list[HostConfig], run_dir: Path) -> HostClaim:
    """Lock each of ``hosts`` for this process and check its router's ports are free.

    Raises:
        HostTakenError: A host runs already, or a router port is taken; nothing of
            this cell is locked then.
    """
    claim = HostClaim()
    try:
        for host in hosts:
            claim.files.append(_lock(run_dir, cell.cell.id, host.name))
        for host in hosts:
            _check_free(cell.cell.id, host, cell.hosts.index(host))
    except BaseException:
        claim.release()
        raise
    return claim
