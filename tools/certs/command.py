"""``hricell certs --config CELL.toml [--out DIR]``: make a cell's CA and certificates.

Exit codes: 0 done; 2 the config or the CA in DIR is unusable (one line on stderr).
"""

from __future__ import annotations

import argparse
import datetime as dt
from pathlib import Path

from rich.console import Console
from rich.table import Table

from configs import resolve
from services.cellconfig import OPERATOR_IDENTITY, load_cell_config
from tools.certs.cell import CertOutcome, give_keys, make_cell_certs

__all__ = ["add_parser", "host_files", "run", "table"]


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``certs`` to the CLI."""
    p = sub.add_parser(
        "certs",
        help="make the cell's CA and a TLS certificate per router, service and the "
        "operator's tools (for [security]; see docs/security.md)",
    )
    p.add_argument("--config", required=True, type=resolve, help="cell config (TOML)")
    p.add_argument(
        "--out",
        type=Path,
        help="folder to write (default: the config's [security] certs folder)",
    )
    p.add_argument("--days", type=int, default=365, help="validity of each certificate, days")
    p.add_argument("--ca-days", type=int, default=3650, help="validity of a new CA, days")
    p.add_argument("--force", action="store_true", help="re-issue every certificate")
    p.add_argument(
        "--new-ca", action="store_true", help="make a new CA (every host then needs new files)"
    )


def table(outcomes: list[CertOutcome], out: Path) -> Table:
    """What was made, per identity, and which host needs which files."""
    t = Table(title=f"certificates in {out}")
    for col in ("identity", "host", "common name", "status", "valid until"):
        t.add_column(col, no_wrap=True)
    for o in outcomes:
        t.add_row(
            o.identity.name,
            o.identity.host or "-",
            o.identity.common_name,
            o.status,
            f"{o.not_after:%Y-%m-%d}",
        )
    return t


def host_files(outcomes: list[CertOutcome]) -> dict[str, list[str]]:
    """Per host, the files it needs (``ca.pem`` and its identities' files); the
    operator's go to whichever machine runs the command-line tools, those of a
    service no host lists to the machine that runs it (``hricell run --host``)."""
    by_host: dict[str, list[str]] = {}
    for o in outcomes:
        if o.identity.name == "ca":
            continue
        if o.identity.name == OPERATOR_IDENTITY:
            host = "(command-line tools)"
        else:
            host = o.identity.host or "(on no host)"
        by_host.setdefault(host, ["ca.pem"]).extend(f.name for f in o.files)
    return by_host


def run(args: argparse.Namespace) -> int:
    """Run ``hricell certs``."""
    if args.days < 1 or args.ca_days < 1:
        raise SystemExit("hricell certs: --days and --ca-days must be at least 1")
    cell = load_cell_config(args.config)
    out = args.out if args.out is not None else cell.certs_dir()
    outcomes = make_cell_certs(
        cell,
        out,
        dt.datetime.now(dt.UTC),
        days=args.days,
        ca_days=args.ca_days,
        force=args.force,
        fresh_ca=args.new_ca,
    )
    notes = give_keys(cell, out)
    console = Console(width=120)
    console.print(table(outcomes, out))
    for note in notes:
        console.print(f"note: {note}", soft_wrap=True)
    for host, files in host_files(outcomes).items():
        console.print(f"{host}: {' '.join(files)}", soft_wrap=True)
    if out.resolve() != cell.certs_dir():
        console.print(
            f"note: {args.config} looks for its certificates in {cell.certs_dir()} "
            "([security] certs)"
        )
    console.print(
        "Each host needs ca.pem and the files of its identities; ca.key stays on this "
        "machine (it is needed to add hosts). Keep the .key files private (mode 600)."
    )
    return 0
