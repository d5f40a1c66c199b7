"""One OS user per service: who each of a host's processes runs as, and the checks that
make it mean something (``[security] users``; docs/security.md, "One OS user per
service").

The private keys are files: a process can take on any identity whose key it can read.
With every process as one user, a compromised service reads the router's key and
publishes as a router (which may forward anything). Run as its own user, with its key
owned by that user and readable by nobody else, a service holds its own identity only.
"""

from __future__ import annotations

import grp
import os
import pwd
import stat
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path

from bus import ConfigError
from services.cellconfig import CellConfig

__all__ = ["RunAs", "check_keys", "check_run_as", "resolve_users", "share_cache"]


@dataclass(frozen=True)
class RunAs:
    """The OS user and group one identity's process runs as."""

    uid: int
    gid: int


def _uid(cell: CellConfig, identity: str, user: str | int) -> int:
    if isinstance(user, int):
        return user
    try:
        return pwd.getpwnam(user).pw_uid
    except KeyError:
        raise ConfigError(
            cell.path, f"security.users.{identity}", f"no OS user {user!r} on this host"
        ) from None


def _gid(cell: CellConfig, group: str | int) -> int:
    if isinstance(group, int):
        return group
    try:
        return grp.getgrnam(group).gr_gid
    except KeyError:
        problem = f"no OS group {group!r} on this host"
        raise ConfigError(cell.path, "security.group", problem) from None


def resolve_users(cell: CellConfig, names: Collection[str] | None = None) -> dict[str, RunAs]:
    """The identities of ``names`` (default: all) that run as a user of their own.

    Raises:
        ConfigError: A user or the group does not exist on this host.
    """
    sec = cell.security
    if not cell.secured or sec is None or not sec.users:
        return {}
    assert sec.group is not None  # the config's check
    gid = _gid(cell, sec.group)
    wanted = set(cell.services) if names is None else set(names)
    return {
        identity: RunAs(_uid(cell, identity, user), gid)
        for identity, user in sec.users.items()
        if identity in wanted
    }


def check_keys(cell: CellConfig, run_as: dict[str, RunAs], names: Collection[str]) -> None:
    """Every key of ``names`` is owned by its process's user and readable by it alone.

    A key of an identity without a user of its own belongs to the launcher's user.

    Raises:
        ConfigError: ``<key file>:owner: ...`` naming the owner, the mode and the fix.
    """
    for name in names:
        _, _, key = cell.identity_files(name)
        st = os.stat(key)
        want = run_as[name].uid if name in run_as else os.geteuid()
        if st.st_uid != want or st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise ConfigError(
                key,
                "owner",
                f"owned by uid {st.st_uid} with mode {stat.S_IMODE(st.st_mode):04o}; {name} "
                f"runs as uid {want}, whose key must be its alone (mode 0600): run "
                f"`hricell certs --config {cell.path}` as root to give each key to its user",
            )


def check_run_as(
    cell: CellConfig, run_as: dict[str, RunAs], euid: int, numba_cache: str | None
) -> None:
    """The launcher can run each process as its user, and they can share a kernel cache.

    Args:
        cell: The cell.
        run_as: From :func:`resolve_users`.
        euid: The launcher's effective uid.
        numba_cache: The launcher's ``NUMBA_CACHE_DIR`` (None if unset).

    Raises:
        ConfigError: Not root while another user is asked for; no shared cache.
    """
    for identity, ra in run_as.items():
        if ra.uid != euid and euid != 0:
            raise ConfigError(
                cell.path,
                f"security.users.{identity}",
                f"running {identity} as uid {ra.uid} needs the launcher to run as root "
                f"(it runs as uid {euid})",
            )
    if run_as and not numba_cache:
        raise ConfigError(
            cell.path,
            "security.users",
            "services run as other users need a kernel cache they can all read and write: "
            "set NUMBA_CACHE_DIR to a folder of the cell's own for the launcher (it makes "
            "the folder writable by security.group); the checkout's in-tree cache is the "
            "launcher user's",
        )


def share_cache(folder: Path, gid: int) -> None:
    """Make ``folder`` (a numba cache) readable and writable by the group ``gid``: its
    files group-owned and group-writable, its folders set-group-id so that what the
    services add stays the group's."""
    folder.mkdir(parents=True, exist_ok=True)
    for path in (folder, *folder.rglob("*")):
        os.chown(path, -1, gid, follow_symlinks=False)
        mode = stat.S_IMODE(path.lstat().st_mode)
        if path.is_dir():
            os.chmod(path, mode | stat.S_IRWXG | stat.S_ISGID)
        elif path.is_file():
            os.chmod(path, mode | stat.S_IRGRP | stat.S_IWGRP)
