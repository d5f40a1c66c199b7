"""The cell configuration (``configs/cell.toml``): hosts, services, bus, launcher.

Loaded once in ``main()`` and passed down. Every service table is validated
against its kind's config type at load time, so a typo anywhere stops the
launch before anything starts, with ``file:field: problem``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import msgspec

from bus import BusConfig, ConfigError, convert_config, read_toml, validate_name
from bus.config import TlsConfig
from bus.configfile import StrictConfig
from services.cell_tables import (
    OPERATOR_IDENTITY,
    CellSection,
    HostConfig,
    LauncherConfig,
    RestartPolicy,
    RouterConfig,
    SecurityConfig,
)
from services.registry import config_type_for, known_kinds

__all__ = [
    "OPERATOR_IDENTITY",
    "CellConfig",
    "CellSection",
    "HostConfig",
    "LauncherConfig",
    "RestartPolicy",
    "RouterConfig",
    "SecurityConfig",
    "ServiceInstance",
    "cell_config_from_data",
    "load_cell_config",
    "router_instance_name",
]


class ServiceInstance(msgspec.Struct, frozen=True, kw_only=True):
    """One ``[services.<name>]`` table after validation.

    Attributes:
        name: Instance name (the table's key); names its health key.
        kind: Which service implementation runs (defaults to ``name``).
        restart: Its restart policy (the launcher's default if not given).
        safety_critical: The launcher logs why whenever it restarts such a
            service; the robot side stays stopped until it is back.
        settings: The kind's own validated config object; ``None`` when the file
            was loaded for another instance only (``load_cell_config(only=...)``).
        nice: Added to the process's nice value when the launcher starts it (0-19):
            perception services a little nicer than the safety supervisor give it
            the cores first when they are all busy on the same frame.
    """

    name: str
    kind: str
    restart: RestartPolicy
    safety_critical: bool
    settings: Any
    nice: int = 0


#: The identity of command-line tools (``hricell record``, ``replay``, ``demo``...) in a
#: secured cell: they may subscribe, and publish only what any service may.
class CellConfig(msgspec.Struct, frozen=True, kw_only=True):
    """The whole cell. Build with :func:`load_cell_config`.

    Attributes:
        path: The file it came from.
        cell: Identity.
        bus: Default bus settings.
        hosts: The hosts, in file order.
        services: Every service instance, by name.
        launcher: Launcher defaults.
        security: TLS and access control, if the file has ``[security]``.
    """

    path: str
    cell: CellSection
    bus: BusConfig
    hosts: tuple[HostConfig, ...]
    services: dict[str, ServiceInstance]
    launcher: LauncherConfig
    security: SecurityConfig | None = None

    @property
    def secured(self) -> bool:
        """TLS and access control are on."""
        return self.security is not None and self.security.enabled

    def host(self, name: str) -> HostConfig:
        """The host called ``name``.

        Raises:
            ConfigError: No such host.
        """
        for h in self.hosts:
            if h.name == name:
                return h
        allowed = ", ".join(h.name for h in self.hosts)
        raise ConfigError(self.path, "hosts", f"no host named {name!r}; hosts are: {allowed}")

    def host_of(self, service: str) -> HostConfig:
        """The host that runs ``service`` (the first one listing it)."""
        for h in self.hosts:
            if service in self.host_services(h):  # the implicit router_<host> included
                return h
        raise ConfigError(self.path, "hosts", f"no host runs service {service!r}")

    def service(self, name: str) -> ServiceInstance:
        """The service instance called ``name``.

        Raises:
            ConfigError: No such instance.
        """
        try:
            return self.services[name]
        except KeyError:
            allowed = ", ".join(sorted(self.services))
            raise ConfigError(
                self.path, "services", f"no service named {name!r}; services are: {allowed}"
            ) from None

    def host_services(self, host: HostConfig) -> tuple[str, ...]:
        """Instances the launcher starts on ``host``: its router first, then its services."""
        router = (router_instance_name(host.name),) if host.router is not None else ()
        return router + tuple(s for s in host.services if s not in router)

    def bus_for(self, host: HostConfig, identity: str = OPERATOR_IDENTITY) -> BusConfig:
        """How ``identity`` (a service instance, or the operator's tools) on ``host``
        joins the bus: in a secured cell, a TLS client with its own certificate.

        Raises:
            ConfigError: The cell is secured and the identity's certificate files
                are missing.
        """
        if host.bus is not None:
            bus = host.bus
        elif host.router is not None:
            bus = msgspec.structs.replace(self.bus, connect=host.router.listen)
        else:
            bus = self.bus
        if not self.secured:
            return bus
        ca, cert, key = self.identity_files(identity)
        tls = TlsConfig(root_ca_certificate=ca, connect_certificate=cert, connect_private_key=key)
        return msgspec.structs.replace(
            bus, mode="client", listen=(), multicast_scouting=False, tls=tls
        )

    def certs_dir(self) -> Path:
        """The folder of the cell's certificates (``[security] certs``, resolved)."""
        certs = self.security.certs if self.security is not None else "certs"
        return (Path(self.path).resolve().parent / certs).resolve()

    def identity_files(self, identity: str, check: bool = True) -> tuple[str, str, str]:
        """(CA certificate, certificate, private key) paths of ``identity``.

        Raises:
            ConfigError: ``check`` and a file is missing.
        """
        d = self.certs_dir()
        files = (d / "ca.pem", d / f"{identity}.pem", d / f"{identity}.key")
        if check:
            for f in files:
                if not f.is_file():
                    raise ConfigError(
                        self.path,
                        "security.certs",
                        f"{f} does not exist; make the cell's certificates with "
                        f"`hricell certs --config {self.path}`",
                    )
        return str(files[0]), str(files[1]), str(files[2])


class _FileLayout(StrictConfig, frozen=True, kw_only=True):
    cell: CellSection
    bus: BusConfig = BusConfig()
    hosts: tuple[HostConfig, ...]
    services: dict[str, dict[str, Any]] = msgspec.field(default_factory=dict)
    launcher: LauncherConfig = LauncherConfig()
    security: SecurityConfig | None = None


_GENERIC_KEYS = ("kind", "restart", "safety_critical", "nice")


def router_instance_name(host: str) -> str:
    """The implicit service instance of ``host``'s router (``router_<host>``)."""
    return f"router_{host}"


def _service_instance(
    name: str, table: dict[str, Any], launcher: LauncherConfig, file: str, typed: bool = True
) -> ServiceInstance:
    field = f"services.{name}"
    try:
        validate_name("service name", name)
    except ValueError as exc:
        raise ConfigError(file, field, str(exc)) from None
    settings_table = {k: v for k, v in table.items() if k not in _GENERIC_KEYS}
    kind = table.get("kind", name)
    if not isinstance(kind, str) or kind not in known_kinds():
        raise ConfigError(
            file,
            f"{field}.kind",
            f"unknown service kind {kind!r}; known kinds: {', '.join(known_kinds())}",
        )
    restart = launcher.restart
    if "restart" in table:
        restart = convert_config(
            table["restart"], RestartPolicy, file=file, prefix=f"{field}.restart"
        )
    safety_critical = table.get("safety_critical", kind == "safety_supervisor")
    if not isinstance(safety_critical, bool):
        raise ConfigError(file, f"{field}.safety_critical", "expected true or false")
    nice = table.get("nice", 0)
    if isinstance(nice, bool) or not isinstance(nice, int) or not 0 <= nice <= 19:
        raise ConfigError(
            file, f"{field}.nice", f"nice = {nice!r}, expected a whole number in 0..19"
        )
    settings = (
        convert_config(settings_table, config_type_for(kind), file=file, prefix=field)
        if typed
        else None
    )
    return ServiceInstance(
        name=name,
        kind=kind,
        restart=restart,
        safety_critical=safety_critical,
        settings=settings,
        nice=nice,
    )


def _check_launcher(launcher: LauncherConfig, file: str) -> None:
    """The hung-service timeouts leave room for late heartbeats and slow starts."""
    timeout, period = launcher.heartbeat_limit_s(), launcher.heartbeat_period_s
    if 0 < timeout < 3 * period:
        raise ConfigError(
            file,
            "launcher.heartbeat_timeout_s",
            f"{timeout:g} s is less than 3 heartbeat periods (3 x {period:g} s): a service "
            "would be killed for a heartbeat or two that came late; make it larger, or 0 "
            "to turn the hung-service check off",
        )
    start = launcher.start_timeout_s
    if 0 < start < timeout:
        raise ConfigError(
            file,
            "launcher.start_timeout_s",
            f"{start:g} s is less than the heartbeat timeout ({timeout:g} s); a starting "
            "service gets at least as long as a running one (or 0: no start timeout)",
        )


def cell_config_from_data(data: dict[str, Any], file: str, only: str | None = None) -> CellConfig:
    """Validate parsed TOML into a :class:`CellConfig` (see :func:`load_cell_config`)."""
    layout = convert_config(data, _FileLayout, file=file)
    _check_launcher(layout.launcher, file)
    services = {
        name: _service_instance(name, table, layout.launcher, file, only in (None, name))
        for name, table in layout.services.items()
    }
    if not layout.hosts:
        raise ConfigError(file, "hosts", "no hosts; a cell needs at least one [[hosts]] table")
    seen_hosts: set[str] = set()
    for i, host in enumerate(layout.hosts):
        if host.name in seen_hosts:
            raise ConfigError(file, f"hosts[{i}].name", f"host {host.name!r} is listed twice")
        seen_hosts.add(host.name)
        for j, svc in enumerate(host.services):
            if svc not in services:
                allowed = ", ".join(sorted(services)) or "(none defined)"
                raise ConfigError(
                    file,
                    f"hosts[{i}].services[{j}]",
                    f"no [services.{svc}] table; defined services: {allowed}",
                )
    for host in layout.hosts:
        name = router_instance_name(host.name)
        if host.router is not None and name not in services:
            services[name] = ServiceInstance(
                name=name,
                kind="router",
                restart=RestartPolicy(policy="always"),
                safety_critical=False,
                settings=config_type_for("router")() if only in (None, name) else None,
            )
    if layout.security is not None and layout.security.enabled:
        _check_security(layout, services, file)
    return CellConfig(
        path=file,
        cell=layout.cell,
        bus=layout.bus,
        hosts=layout.hosts,
        services=services,
        launcher=layout.launcher,
        security=layout.security,
    )


def _check_security(layout: _FileLayout, services: dict[str, ServiceInstance], file: str) -> None:
    """A secured cell's links are all TLS, and its identities are unambiguous."""

    def tls_only(field: str, endpoints: tuple[str, ...]) -> None:
        for j, ep in enumerate(endpoints):
            if not ep.startswith("tls/"):
                raise ConfigError(
                    file,
                    f"{field}[{j}]",
                    f"{ep!r} is not a tls/ endpoint; with [security] enabled every router "
                    "endpoint and every endpoint a service connects to must be tls/",
                )

    if OPERATOR_IDENTITY in services:
        raise ConfigError(
            file,
            f"services.{OPERATOR_IDENTITY}",
            f"{OPERATOR_IDENTITY!r} is the identity of the command-line tools in a "
            "secured cell; name the service otherwise",
        )
    assert layout.security is not None
    routed = {h.name for h in layout.hosts if h.router is not None}
    for name in layout.security.router_names:
        if name not in routed:
            raise ConfigError(
                file,
                f"security.router_names.{name}",
                f"no host {name!r} with a [hosts.router]; hosts with routers: "
                f"{', '.join(sorted(routed)) or '(none)'}",
            )
    for identity, user in layout.security.users.items():
        if identity not in services:
            raise ConfigError(
                file,
                f"security.users.{identity}",
                f"no service or router {identity!r} in the cell; identities: "
                f"{', '.join(sorted(services))}",
            )
        if user == "" or (isinstance(user, int) and user < 0):
            raise ConfigError(
                file, f"security.users.{identity}", f"{user!r} is no user name or uid >= 0"
            )
    group = layout.security.group
    bad_group = group is None or group == "" or (isinstance(group, int) and group < 0)
    if layout.security.users and bad_group:
        raise ConfigError(
            file,
            "security.group",
            f"{group!r}: with security.users, the group (a name or gid >= 0) the processes "
            "run as their own users share the cell's kernel cache through",
        )
    # Identities a service brings in for others (a ROS 2 bridge's ROS nodes): a name
    # that is also a service's would give those others the service's rights.
    for name, svc in services.items():
        for identity in getattr(svc.settings, "extra_identities", lambda: ())():
            if identity in services or identity == OPERATOR_IDENTITY:
                raise ConfigError(
                    file,
                    f"services.{name}",
                    f"identity {identity!r} for its peers is also the name of "
                    f"{'the command-line tools' if identity == OPERATOR_IDENTITY else 'a service'}"
                    "; a certificate of that name would carry both's rights: choose another",
                )
    for i, host in enumerate(layout.hosts):
        if host.router is not None:
            tls_only(f"hosts[{i}].router.listen", host.router.listen)
            tls_only(f"hosts[{i}].router.connect", host.router.connect)
        if host.bus is not None:
            tls_only(f"hosts[{i}].bus.connect", host.bus.connect)
        elif host.router is None:
            tls_only("bus.connect", layout.bus.connect)


def load_cell_config(path: str | Path, only: str | None = None) -> CellConfig:
    """Load and validate a cell config file.

    Args:
        path: The cell's TOML file.
        only: Convert just this service instance's settings; every other instance
            keeps ``settings=None`` (its kind, restart policy and host are still
            checked). A service process passes its own name: it then imports its
            own kind's settings module only, not every kind's libraries (the
            launcher has validated the whole file before starting it).

    Raises:
        ConfigError: Anything is missing, unknown or invalid; the message is
            ``file:field: problem``.
    """
    return cell_config_from_data(read_toml(path), str(path), only)
