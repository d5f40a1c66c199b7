"""Security of a cell, the pure parts: the [security] section, the generated access
control (evaluated with zenoh's merge rule), and `hricell certs`' files."""

from __future__ import annotations

import datetime as dt
import json
import re
import stat
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from hypothesis import given, settings
from hypothesis import strategies as st

from bus import ConfigError, HricellError
from bus.config import AccessControl
from bus.keys import STREAMS
from services.cellconfig import OPERATOR_IDENTITY, CellConfig, load_cell_config
from services.registry import KINDS
from services.runtime.access_control import PROTECTED, cell_access_control, publishers_of
from services.runtime.router_session import router_bus_config
from tools.certs import CertError
from tools.certs.cell import cell_identities, make_cell_certs
from tools.cli import main

from ..conftest import REPO_ROOT

SECURED = """
[cell]
id = "sc"

[security]
certs = "certs"

[[hosts]]
name = "cellpc"
services = ["safety", "events", "robot", "sim", "assembly", "ar"]

[hosts.router]
listen = ["tls/127.0.0.1:17999"]

[services.safety]
kind = "safety_supervisor"

[services.events]
kind = "event_handler"

[services.robot]
kind = "robot"

[services.sim]
kind = "sim"

[services.assembly]
kind = "assembly"

[services.ar]
kind = "ar_overlay"
"""

NOW = dt.datetime(2026, 1, 1, tzinfo=dt.UTC)


def _matches(key_expr: str, key: str) -> bool:
    """Does the (wildcard) key expression ``key_expr`` include the concrete ``key``?"""
    parts = []
    for chunk in key_expr.split("/"):
        parts.append(".*" if chunk == "**" else "[^/]+" if chunk == "*" else re.escape(chunk))
    return re.fullmatch("/".join(parts).replace("/.*", "(/.*)?"), key) is not None


def may_publish(acl: AccessControl, common_name: str, key: str) -> bool:
    """zenoh's decision for an ingress put: default deny; allowed if a policy of any
    subject naming ``common_name`` has an allow rule including ``key`` and none of
    that subject's deny rules does (the generated config has no deny rules)."""
    rules = {r.id: r for r in acl.rules}
    names = {s.id for s in acl.subjects if common_name in s.cert_common_names}
    allowed = False
    for p in acl.policies:
        if not names & set(p.subjects):
            continue
        for rid in p.rules:
            r = rules[rid]
            applies = "ingress" in r.flows and "put" in r.messages
            if applies and any(_matches(k, key) for k in r.key_exprs):
                if r.permission == "deny":
                    return False
                allowed = True
    return allowed


def _concrete(pattern: str) -> str:
    return "hricell/sc/" + re.sub(r"\{[a-z_]+\}", "front", pattern)


def test_only_the_listed_kinds_may_publish_protected_streams(
    write_config: Callable[..., Path],
) -> None:
    cell = load_cell_config(write_config(SECURED))
    acl = cell_access_control(cell)
    assert all(r.permission == "allow" for r in acl.rules)  # a deny would beat every allow
    sec = cell.security
    assert sec is not None
    cn = {n: sec.common_name("sc", n) for n in [*cell.services, OPERATOR_IDENTITY]}
    kind = {n: s.kind for n, s in cell.services.items()} | {OPERATOR_IDENTITY: "operator"}
    for spec in STREAMS:
        key = _concrete(spec.pattern)
        allowed_kinds = publishers_of(spec.pattern)
        for name in cn:
            # Routers forward everything of the cell: they enforce for their own clients.
            expected = (
                kind[name] == "router" or allowed_kinds is None or kind[name] in allowed_kinds
            )
            assert may_publish(acl, cn[name], key) == expected, (name, key)
    # The three the issue names, spelled out.
    assert may_publish(acl, cn["safety"], "hricell/sc/safety/speed_override")
    assert not may_publish(acl, cn["assembly"], "hricell/sc/safety/speed_override")
    assert may_publish(acl, cn["robot"], "hricell/sc/robot/driver/override")
    assert not may_publish(acl, cn["safety"], "hricell/sc/robot/driver/override")
    assert may_publish(acl, cn["events"], "hricell/sc/robot/command")
    assert not may_publish(acl, cn["assembly"], "hricell/sc/robot/command")
    assert may_publish(acl, cn["sim"], "hricell/sc/camera/front/depth")
    assert not may_publish(acl, cn["ar"], "hricell/sc/camera/front/depth")
    assert may_publish(acl, cn["ar"], "hricell/sc/camera/front/overlay_jpeg")
    # What one service produces for others to act on: a part handed out or a move
    # finished that never happened.
    assert may_publish(acl, cn["ar"], "hricell/sc/ar/real_parts")
    assert not may_publish(acl, cn["assembly"], "hricell/sc/ar/real_parts")
    assert not may_publish(acl, cn["assembly"], "hricell/sc/human/gestures")
    assert not may_publish(acl, cn["assembly"], "hricell/sc/robot/result")
    assert may_publish(acl, cn["events"], "hricell/sc/commands/program/result")
    assert not may_publish(acl, cn["assembly"], "hricell/sc/commands/program/result")
    assert may_publish(acl, cn["assembly"], "hricell/sc/commands/program")  # open
    # Keys outside the scheme or the cell, and unknown names: nobody.
    assert not may_publish(acl, cn["safety"], "hricell/sc/not/a/stream")
    assert not may_publish(acl, cn["safety"], "hricell/other/safety/speed_override")
    assert not may_publish(acl, "stranger.sc.hricell", "hricell/sc/human/skeletons")
    # The router forwards everything of the cell (other hosts' routers trust it) ...
    assert may_publish(acl, cn["router_cellpc"], "hricell/sc/safety/speed_override")
    # ... but a router does not take its own certificate as a router's: in this cell of
    # one router, a session holding router_cellpc.key may publish what anyone may.
    own = cell_access_control(cell, "cellpc")
    assert not any(s.id == "routers" for s in own.subjects)
    assert not may_publish(own, cn["router_cellpc"], "hricell/sc/safety/speed_override")
    assert may_publish(own, cn["router_cellpc"], "hricell/sc/ar/command")
    # A heartbeat only in one's own name (a forged one told the event handler its robot
    # restarted, or kept a hung service from being restarted).
    assert may_publish(acl, cn["robot"], "hricell/sc/health/robot")
    assert may_publish(acl, cn["safety"], "hricell/sc/health/safety")
    assert not may_publish(acl, cn["safety"], "hricell/sc/health/robot")
    assert not may_publish(acl, cn[OPERATOR_IDENTITY], "hricell/sc/health/robot")
    assert not may_publish(acl, cn["assembly"], "hricell/sc/health/*")


def test_every_protected_pattern_is_a_stream() -> None:
    patterns = {s.pattern for s in STREAMS}
    assert set(PROTECTED) <= patterns, set(PROTECTED) - patterns
    # A new camera stream is protected until someone says who writes it.
    assert publishers_of("camera/{camera}/infrared") is not None


@settings(max_examples=60, deadline=None)
@given(
    kinds=st.lists(
        st.sampled_from(["safety_supervisor", "event_handler", "robot", "sim", "camera", "viewer"]),
        min_size=1,
        max_size=6,
    ),
    stream=st.sampled_from([s.pattern for s in STREAMS]),
)
def test_no_identity_outside_the_allowed_kinds_publishes_a_protected_stream(
    kinds: list[str], stream: str
) -> None:
    from services.cellconfig import cell_config_from_data

    services = {f"s{i}": {"kind": k} for i, k in enumerate(kinds)}
    for name, table in services.items():
        if table["kind"] == "camera":
            table |= {"source": "replay", "file": "x.mcap", "name": name}
    data = {
        "cell": {"id": "sc"},
        "security": {},
        "hosts": [
            {
                "name": "a",
                "services": list(services),
                "router": {"listen": ["tls/127.0.0.1:17999"]},
            }
        ],
        "services": services,
    }
    cell = cell_config_from_data(data, "<memory>")
    acl = cell_access_control(cell)
    allowed = publishers_of(stream)
    for name, svc in cell.services.items():
        if svc.kind == "router":
            continue
        cn = cell.security.common_name("sc", name)  # type: ignore[union-attr]
        assert may_publish(acl, cn, _concrete(stream)) == (allowed is None or svc.kind in allowed)


def test_generated_access_control_is_accepted_by_zenoh(write_config: Callable[..., Path]) -> None:
    cfg = write_config(SECURED)
    cell = load_cell_config(cfg)
    make_cell_certs(cell, cell.certs_dir(), NOW)
    bus = router_bus_config(cell, cell.host("cellpc"))
    zc = zenoh.Config()
    for path, value in bus.zenoh_json5().items():
        zc.insert_json5(path, value)  # raises on a field zenoh does not know
    acl = json.loads(bus.zenoh_json5()["access_control"])
    assert acl["default_permission"] == "deny" and acl["enabled"] is True
    assert bus.tls is not None and bus.tls.enable_mtls and bus.mode == "router"


def test_secured_services_are_tls_clients_with_their_own_certificate(
    write_config: Callable[..., Path],
) -> None:
    cell = load_cell_config(write_config(SECURED))
    host = cell.host("cellpc")
    with pytest.raises(ConfigError, match=r"security\.certs: .*ca\.pem does not exist"):
        cell.bus_for(host, "safety")
    make_cell_certs(cell, cell.certs_dir(), NOW)
    bus = cell.bus_for(host, "safety")
    assert bus.mode == "client" and bus.listen == () and not bus.multicast_scouting
    assert bus.connect == ("tls/127.0.0.1:17999",)
    assert bus.tls is not None and bus.tls.connect_certificate.endswith("/certs/safety.pem")
    assert cell.bus_for(host).tls.connect_certificate.endswith("/operator.pem")  # type: ignore[union-attr]


def test_an_open_cell_is_unchanged(write_config: Callable[..., Path]) -> None:
    text = SECURED.replace("tls/", "tcp/").replace('certs = "certs"', "enabled = false")
    cell = load_cell_config(write_config(text))
    bus = cell.bus_for(cell.host("cellpc"), "safety")
    assert bus.mode == "peer" and bus.tls is None
    assert router_bus_config(cell, cell.host("cellpc")).access_control is None


@pytest.mark.parametrize(
    ("edit", "field", "words"),
    [
        (lambda t: t.replace("tls/127", "tcp/127"), "hosts[0].router.listen[0]", "not a tls/"),
        (
            lambda t: (
                t.replace('services = ["safety"', 'services = ["operator", "safety"')
                + '\n[services.operator]\nkind = "viewer"\n'
            ),
            "services.operator",
            "command-line tools",
        ),
        (
            lambda t: t + "\n[security.router_names]\nnowhere = ['x']\n",
            "security.router_names.nowhere",
            "no host",
        ),
        (lambda t: t.replace('certs = "certs"', "certz = 1"), "security", "unknown field"),
        (
            lambda t: t.replace(
                'certs = "certs"', 'certs = "certs"\ngroup = 5\nusers = {nobody = 7}'
            ),
            "security.users.nobody",
            "no service or router 'nobody'",
        ),
        (
            lambda t: t.replace('certs = "certs"', 'certs = "certs"\nusers = {safety = 7}'),
            "security.group",
            "with security.users",
        ),
        (
            lambda t: t.replace(
                'certs = "certs"', 'certs = "certs"\ngroup = 5\nusers = {safety = -1}'
            ),
            "security.users.safety",
            "no user name or uid",
        ),
    ],
)
def test_security_mistakes_name_the_field(
    write_config: Callable[..., Path], edit: Callable[[str], str], field: str, words: str
) -> None:
    path = write_config(edit(SECURED))
    with pytest.raises(ConfigError) as err:
        load_cell_config(path)
    assert f"{path}:{field}" in str(err.value) and words in str(err.value)


def _cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_certs_are_made_kept_and_completed(write_config: Callable[..., Path]) -> None:
    secured = SECURED + '\n[security.router_names]\ncellpc = ["cell.local"]\n'
    cell = load_cell_config(write_config(secured))
    out = cell.certs_dir()
    first = make_cell_certs(cell, out, NOW)
    assert {o.status for o in first} == {"new"}
    names = [o.identity.name for o in first]
    assert names[:2] == ["ca", "router_cellpc"] and names[-1] == OPERATOR_IDENTITY
    ca = _cert(out / "ca.pem")
    for o in first[1:]:
        cert = _cert(out / f"{o.identity.name}.pem")
        cert.verify_directly_issued_by(ca)
        cn = cert.subject.get_attributes_for_oid(x509.oid.NameOID.COMMON_NAME)[0].value
        assert cn == o.identity.common_name
        assert stat.S_IMODE((out / f"{o.identity.name}.key").stat().st_mode) == 0o600
    san = _cert(out / "router_cellpc.pem").extensions.get_extension_for_class(
        x509.SubjectAlternativeName
    )
    assert {str(v) for v in san.value.get_values_for_type(x509.IPAddress)} == {"127.0.0.1"}
    assert set(san.value.get_values_for_type(x509.DNSName)) == {"cellpc", "cell.local"}
    assert stat.S_IMODE((out / "ca.key").stat().st_mode) == 0o600

    # Again: everything kept. A host added: only its identities are new.
    assert {o.status for o in make_cell_certs(cell, out, NOW)} == {"kept"}
    text = secured.replace(
        "[services.safety]",
        '[[hosts]]\nname = "vision"\nservices = ["cam"]\n[hosts.router]\n'
        'listen = ["tls/10.0.0.7:7447"]\nconnect = ["tls/127.0.0.1:17999"]\n\n'
        '[services.cam]\nkind = "camera"\nsource = "replay"\nfile = "x.mcap"\nname = "cam"\n\n'
        "[services.safety]",
    )
    bigger = load_cell_config(write_config(text, "bigger.toml"))
    status = {o.identity.name: o.status for o in make_cell_certs(bigger, out, NOW)}
    assert status.pop("router_vision") == "new" and status.pop("cam") == "new"
    assert set(status.values()) == {"kept"}
    # A service no host runs gets no key (row 11 of issue 26).
    unrun = load_cell_config(
        write_config(text.replace('services = ["cam"]', "services = []"), "unrun.toml")
    )
    assert "cam" not in {o.identity.name for o in make_cell_certs(unrun, out, NOW)}
    # Close to expiry: renewed; --force: everything renewed, the CA kept.
    later = NOW + dt.timedelta(days=340)
    assert all(
        o.status == "renewed"
        for o in make_cell_certs(bigger, out, later)
        if o.identity.name != "ca"
    )
    forced = make_cell_certs(bigger, out, later, force=True)
    assert forced[0].status == "kept" and {o.status for o in forced[1:]} == {"renewed"}


def test_a_ca_of_another_cell_is_refused(write_config: Callable[..., Path], tmp_path: Path) -> None:
    cell = load_cell_config(write_config(SECURED))
    other = load_cell_config(write_config(SECURED.replace('id = "sc"', 'id = "zz"'), "zz.toml"))
    make_cell_certs(other, tmp_path / "shared", NOW)
    with pytest.raises(CertError, match="this CA is for cell 'zz', not 'sc'"):
        make_cell_certs(cell, tmp_path / "shared", NOW)
    (tmp_path / "shared" / "ca.key").unlink()
    with pytest.raises(CertError, match=r"ca\.key: missing"):
        make_cell_certs(other, tmp_path / "shared", NOW)
    assert isinstance(CertError("x", "y"), HricellError)


def test_hricell_certs_command(
    write_config: Callable[..., Path], capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = write_config(SECURED)
    assert main(["certs", "--config", str(cfg)]) == 0
    out = capsys.readouterr().out
    assert "router_cellpc.sc.hricell" in out and "cellpc: ca.pem router_cellpc.pem" in out
    cell: CellConfig = load_cell_config(cfg)
    assert {p.name for p in cell.certs_dir().iterdir()} == {"ca.pem", "ca.key"} | {
        f"{i.name}.{ext}" for i in cell_identities(cell) for ext in ("pem", "key")
    }


def test_the_docs_table_of_what_each_identity_may_publish_is_the_access_controls() -> None:
    """docs/security.md "What each identity can do" lists, per kind, exactly the
    protected streams ``publishers_of`` gives it (which the access control enforces,
    checked above for every identity and stream)."""
    text = (REPO_ROOT / "docs" / "security.md").read_text()
    section = text.split("## What each identity can do", 1)[1].split("\n## ", 1)[0]
    protected = {s.pattern for s in STREAMS if publishers_of(s.pattern) is not None}
    rows: dict[str, set[str]] = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 3 or not re.fullmatch(r"`[a-z0-9_]+`", cells[0]):
            continue
        named = set(re.findall(r"`([^`]+)`", cells[1]))
        but = cells[1].startswith("every protected stream but")
        rows[cells[0].strip("`")] = protected - named if but else named
    kinds = {*KINDS, OPERATOR_IDENTITY} - {"router"}  # the router's is prose below it
    assert set(rows) == kinds, set(rows) ^ kinds
    for kind, listed in rows.items():
        allowed = {p for p in protected if kind in (publishers_of(p) or ())}
        assert listed == allowed, (kind, listed ^ allowed)
