"""A cell's identities and their certificate files.

Identities: one per service instance (the routers ``router_<host>`` included) and
``operator`` for the command-line tools. Each gets ``<identity>.pem`` and
``<identity>.key`` beside the cell CA's ``ca.pem`` (and ``ca.key``, which only the
machine that makes certificates needs).
"""

from __future__ import annotations

import datetime as dt
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from cryptography import x509
from cryptography.exceptions import InvalidSignature

from bus import ConfigError
from services.cellconfig import OPERATOR_IDENTITY, CellConfig, SecurityConfig
from services.runtime.access_control import ros2_identities
from tools.certs.core import (
    CertificateAuthority,
    ca_cell_id,
    common_name_of,
    issue_cert,
    load_ca,
    new_ca,
)
from tools.certs.errors import CertError

__all__ = [
    "CertOutcome",
    "Identity",
    "cell_identities",
    "give_keys",
    "make_cell_certs",
    "router_names",
]

#: A certificate expiring sooner than this is renewed by ``hricell certs``.
RENEW_BEFORE = dt.timedelta(days=30)

_DNS_LABEL = re.compile(r"^[a-z0-9]([a-z0-9-]{0,61}[a-z0-9])?$")


@dataclass(frozen=True)
class Identity:
    """One certificate holder of a cell.

    Attributes:
        name: Its file stem (service instance name, ``router_<host>``, ``operator``).
        common_name: Its certificate common name (what access control matches).
        host: The host it runs on (``""``: any, or none listed).
        names: DNS names / IP addresses it is reached at (routers only).
    """

    name: str
    common_name: str
    host: str
    names: tuple[str, ...] = ()


def _endpoint_address(endpoint: str) -> str:
    """``tls/10.0.0.2:7447`` -> ``10.0.0.2``; ``tls/[::1]:7447`` -> ``::1``."""
    addr = endpoint.partition("/")[2].split("#", 1)[0]
    host = addr.rpartition(":")[0] if ":" in addr else addr
    return host.strip("[]")


def router_names(cell: CellConfig, host: str, security: SecurityConfig) -> tuple[str, ...]:
    """What a host's router certificate names: the addresses it listens on, the host
    name if it is a valid DNS name, and ``[security.router_names]`` for the host."""
    h = cell.host(host)
    names: list[str] = []
    if _DNS_LABEL.match(host):
        names.append(host)
    for ep in h.router.listen if h.router is not None else ():
        addr = _endpoint_address(ep)
        if addr:
            names.append(addr)
    names.extend(security.router_names.get(host, ()))
    return tuple(dict.fromkeys(names))


def cell_identities(cell: CellConfig) -> tuple[Identity, ...]:
    """Every identity of ``cell``: routers first, then the services some host runs, then
    the operator."""
    sec = cell.security or SecurityConfig()
    cid = cell.cell.id
    out: list[Identity] = []
    for h in cell.hosts:
        if h.router is not None:
            name = f"router_{h.name}"
            out.append(
                Identity(name, sec.common_name(cid, name), h.name, router_names(cell, h.name, sec))
            )
    for name, svc in sorted(cell.services.items()):
        if svc.kind == "router":
            continue
        host = next((h.name for h in cell.hosts if name in h.services), "")
        if not host:
            continue  # a service no host runs needs no key: one less secret lying about
        out.append(Identity(name, sec.common_name(cid, name), host))
    out.append(Identity(OPERATOR_IDENTITY, sec.common_name(cid, OPERATOR_IDENTITY), ""))
    # ROS 2 nodes joining through a bridge (their zenoh config takes this key)
    for ros in sorted(ros2_identities(cell)):
        out.append(Identity(ros, sec.common_name(cid, ros), ""))
    return tuple(out)


@dataclass(frozen=True)
class CertOutcome:
    """What ``make_cell_certs`` did for one identity (``ca`` for the CA)."""

    identity: Identity
    status: Literal["new", "kept", "renewed"]
    not_after: dt.datetime
    files: tuple[Path, ...]


def _write(path: Path, data: bytes, private: bool) -> None:
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def _san_names(cert: x509.Certificate) -> set[str]:
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return set()
    return {str(v) for v in san.get_values_for_type(x509.DNSName)} | {
        str(v) for v in san.get_values_for_type(x509.IPAddress)
    }


def _current(path: Path, ca: CertificateAuthority, ident: Identity, now: dt.datetime) -> bool:
    """The certificate at ``path`` is from ``ca``, for ``ident``, and not about to expire."""
    try:
        cert = x509.load_pem_x509_certificate(path.read_bytes())
        cert.verify_directly_issued_by(ca.cert)
    except (OSError, ValueError, TypeError, InvalidSignature):
        return False
    if common_name_of(cert) != ident.common_name:
        return False
    if _san_names(cert) != set(ident.names):
        return False
    return cert.not_valid_after_utc - now > RENEW_BEFORE


def _load_or_make_ca(
    out: Path, cell_id: str, now: dt.datetime, days: int, fresh: bool
) -> tuple[CertificateAuthority, bool]:
    cert_path, key_path = out / "ca.pem", out / "ca.key"
    if not fresh and cert_path.exists():
        if not key_path.exists():
            raise CertError(
                str(key_path),
                "missing: new certificates need the CA's key (kept where they are made); "
                "copy it back, or make a new CA with --new-ca (every host needs new files)",
            )
        ca = load_ca(cert_path.read_bytes(), key_path.read_bytes(), str(cert_path))
        made_for = ca_cell_id(ca)
        if made_for != cell_id:
            raise CertError(
                str(cert_path),
                f"this CA is for cell {made_for!r}, not {cell_id!r}; each cell has its own "
                "CA: use another --out, or --new-ca",
            )
        if ca.cert.not_valid_after_utc - now <= RENEW_BEFORE:
            raise CertError(
                str(cert_path),
                f"the CA expires on {ca.cert.not_valid_after_utc:%Y-%m-%d}; make a new one "
                "with --new-ca (every host needs new files)",
            )
        return ca, False
    ca = new_ca(cell_id, now, days)
    _write(key_path, ca.key_pem(), private=True)
    _write(cert_path, ca.cert_pem(), private=False)
    return ca, True


def make_cell_certs(
    cell: CellConfig,
    out: Path,
    now: dt.datetime,
    days: int = 365,
    ca_days: int = 3650,
    force: bool = False,
    fresh_ca: bool = False,
) -> list[CertOutcome]:
    """Make (or complete) the certificates of ``cell`` in ``out``.

    The CA in ``out`` is reused if there is one (so hosts already set up keep
    working when one is added); a certificate that is current (from this CA, for
    the same identity and names, not expiring within 30 days) is kept unless
    ``force``.

    Args:
        cell: The cell.
        out: The folder (created).
        now: The time of issue (UTC).
        days: Validity of the identities' certificates, days.
        ca_days: Validity of a new CA, days.
        force: Re-issue every identity's certificate.
        fresh_ca: Make a new CA (and so new certificates for everyone).

    Raises:
        CertError: The CA in ``out`` is unreadable, for another cell or expiring.
    """
    out.mkdir(parents=True, exist_ok=True)
    ca, new = _load_or_make_ca(out, cell.cell.id, now, ca_days, fresh_ca)
    ca_ident = Identity("ca", ca.common_name, "")
    outcomes = [
        CertOutcome(
            ca_ident, "new" if new else "kept", ca.cert.not_valid_after_utc, (out / "ca.pem",)
        )
    ]
    for ident in cell_identities(cell):
        cert_path, key_path = out / f"{ident.name}.pem", out / f"{ident.name}.key"
        files = (cert_path, key_path)
        if not (force or new) and key_path.exists() and _current(cert_path, ca, ident, now):
            cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
            outcomes.append(CertOutcome(ident, "kept", cert.not_valid_after_utc, files))
            continue
        existed = cert_path.exists()
        issued = issue_cert(ca, ident.common_name, ident.names, now, days)
        _write(key_path, issued.key_pem(), private=True)
        _write(cert_path, issued.cert_pem(), private=False)
        status: Literal["new", "renewed"] = "renewed" if existed else "new"
        outcomes.append(CertOutcome(ident, status, issued.cert.not_valid_after_utc, files))
    return outcomes


def give_keys(cell: CellConfig, out: Path) -> list[str]:
    """Give each key of an identity with an OS user of its own (``[security] users``)
    to that user, readable by it alone (mode 0600); the others stay this user's.

    Returns:
        What could not be done here (a user this machine does not know: its key is to
        be given on its host), one line each.

    Raises:
        CertError: Giving a key to another user needs root.
    """
    from services.launcher.run_as import resolve_users

    sec = cell.security
    if sec is None or not sec.users:
        return []
    notes: list[str] = []
    for identity, user in sec.users.items():
        key = out / f"{identity}.key"
        if not key.exists():
            continue
        try:
            uid = resolve_users(cell, [identity])[identity].uid
        except ConfigError as exc:
            notes.append(f"{key.name}: {exc.problem}; on its host: chown {user} {key.name}")
            continue
        if uid != os.geteuid() and os.geteuid() != 0:
            raise CertError(
                str(key),
                f"giving it to uid {uid} (security.users.{identity}) needs root; run "
                "`hricell certs` as root",
            )
        os.chown(key, uid, -1)
        os.chmod(key, 0o600)
    return notes
