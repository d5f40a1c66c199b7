"""The tables of a cell config (``[cell]``, ``[[hosts]]`` and their routers, a
service's ``restart``, ``[launcher]``, ``[security]``); the cell config itself and its
loading are :mod:`services.cellconfig`."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from bus import BusConfig, validate_name
from bus.config import validate_endpoint
from bus.configfile import StrictConfig

__all__ = [
    "OPERATOR_IDENTITY",
    "CellSection",
    "HostConfig",
    "LauncherConfig",
    "RestartPolicy",
    "RouterConfig",
    "SecurityConfig",
]

PositiveFloat = Annotated[float, msgspec.Meta(gt=0.0)]


class CellSection(StrictConfig, frozen=True, kw_only=True):
    """``[cell]``: the cell's identity."""

    id: str
    description: str = ""

    def __post_init__(self) -> None:
        validate_name("cell id", self.id)


class RouterConfig(StrictConfig, frozen=True, kw_only=True):
    """``[hosts.router]``: the zenoh router a host runs for its services.

    Attributes:
        listen: Endpoints the router listens on (its services connect here).
        connect: Other hosts' routers to link with.
    """

    listen: tuple[str, ...]
    connect: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.listen:
            raise ValueError("router.listen is empty; a router needs at least one endpoint")
        for endpoint in (*self.listen, *self.connect):
            validate_endpoint(endpoint)


class HostConfig(StrictConfig, frozen=True, kw_only=True):
    """``[[hosts]]``: one machine of the cell and the services it runs.

    Attributes:
        name: Host name used with ``hricell launch --host``.
        services: Service instance names (keys of ``[services.*]``) it runs.
        router: The router it runs, if any.
        bus: How its services join the bus; by default they are peers that
            connect to the host's router (or to the cell's ``[bus]``).
    """

    name: str
    services: tuple[str, ...] = ()
    router: RouterConfig | None = None
    bus: BusConfig | None = None

    def __post_init__(self) -> None:
        validate_name("host name", self.name)


class RestartPolicy(StrictConfig, frozen=True, kw_only=True):
    """When and how fast the launcher restarts a service that exited.

    Attributes:
        policy: ``on-failure`` (non-zero exit or signal), ``always`` or ``never``.
        backoff_initial_s: Delay before the first restart.
        backoff_factor: Each further restart waits this much longer.
        backoff_max_s: Longest wait between restarts.
        reset_after_s: A process that ran this long resets the backoff.
    """

    policy: Literal["on-failure", "always", "never"] = "on-failure"
    backoff_initial_s: PositiveFloat = 0.5
    backoff_factor: Annotated[float, msgspec.Meta(ge=1.0)] = 2.0
    backoff_max_s: PositiveFloat = 10.0
    reset_after_s: PositiveFloat = 30.0


class LauncherConfig(StrictConfig, frozen=True, kw_only=True):
    """``[launcher]``: defaults for every service the launcher starts.

    Attributes:
        restart: Default restart policy.
        heartbeat_period_s: How often services publish ``health/<name>``.
        stop_timeout_s: Grace time after SIGTERM before SIGKILL.
        heartbeat_timeout_s: A service whose process runs but whose heartbeat has
            been missing this long is hung: the launcher stops it (SIGTERM, SIGKILL
            after ``stop_timeout_s``) and restarts it by its policy. At least 3
            heartbeat periods; 0 turns the check off (a service paused in a debugger
            is then left alone). Unset: 20 heartbeat periods, at least 20 s (a
            short period for quick health reports does not shorten it; the safety
            path does not wait for it, a stale input stops the robot within its own
            deadline, while a service killed on a loaded machine costs seconds of
            start-up and adds to the load); see :meth:`heartbeat_limit_s`.
        start_timeout_s: The same for a service that has sent no heartbeat yet, or
            only ``starting`` ones (start-up can take long on a cold machine), or
            whose loop thread keeps using CPU while silent (compiling, or starved on
            a loaded machine): at least the heartbeat timeout; 0 turns it off.
    """

    restart: RestartPolicy = RestartPolicy()
    heartbeat_period_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 0.5
    stop_timeout_s: PositiveFloat = 5.0
    heartbeat_timeout_s: Annotated[float, msgspec.Meta(ge=0.0)] | None = None
    start_timeout_s: Annotated[float, msgspec.Meta(ge=0.0)] = 120.0

    def heartbeat_limit_s(self) -> float:
        """The heartbeat timeout in force, seconds (0: off)."""
        if self.heartbeat_timeout_s is None:
            return max(20.0, 20 * self.heartbeat_period_s)
        return self.heartbeat_timeout_s


OPERATOR_IDENTITY = "operator"


class SecurityConfig(StrictConfig, frozen=True, kw_only=True):
    """``[security]``: TLS with per-identity certificates and router access control.

    With it enabled every service is a zenoh *client* of its host's router over
    ``tls/`` with mutual authentication (a peer would reach other peers directly,
    past the router's access control), and each router enforces the access
    control generated from the cell (see docs/security.md).

    Attributes:
        enabled: Turn it on (``false`` keeps the table but runs the cell open).
        certs: Folder of the certificates ``hricell certs`` makes, relative to the
            config file: ``ca.pem`` and ``<identity>.pem`` / ``<identity>.key`` for
            each router (``router_<host>``), service instance and ``operator``.
        router_names: Per host, further DNS names or IP addresses other hosts dial
            its router by (the router's certificate must name them; its listen
            addresses are included already).
        users: Per identity (a service instance, or a host's router
            ``router_<host>``), the OS user (name or uid) the launcher runs it as;
            ``hricell certs`` gives the identity's key to that user alone. The others
            run as the launcher's user. The launcher must then run as root.
        group: The OS group (name or gid) of every process run as a user of its
            own: they share the cell's kernel cache through it. Needed with ``users``.
    """

    enabled: bool = True
    certs: str = "certs"
    router_names: dict[str, tuple[str, ...]] = msgspec.field(default_factory=dict)
    users: dict[str, str | int] = msgspec.field(default_factory=dict)
    group: str | int | None = None

    def common_name(self, cell_id: str, identity: str) -> str:
        """The certificate common name of ``identity`` (what access control matches)."""
        return f"{identity}.{cell_id}.hricell"
