"""The zenoh session a host's router opens: its endpoints, and in a secured cell its
certificate (for listening and for linking with other hosts' routers) and the cell's
access control."""

from __future__ import annotations

import msgspec

from bus import BusConfig, ConfigError
from bus.config import TlsConfig
from services.cellconfig import CellConfig, HostConfig, router_instance_name
from services.runtime.access_control import cell_access_control

__all__ = ["router_bus_config"]


def router_bus_config(cell: CellConfig, host: HostConfig) -> BusConfig:
    """The router session of ``host``.

    Raises:
        ConfigError: The host has no ``[hosts.router]``, or the cell is secured and
            the router's certificate files are missing.
    """
    if host.router is None:
        raise ConfigError(
            cell.path,
            f"hosts.{host.name}.router",
            "host runs a router service but has no [hosts.router] table",
        )
    bus = msgspec.structs.replace(
        cell.bus, mode="router", listen=host.router.listen, connect=host.router.connect
    )
    if not cell.secured:
        return bus
    ca, cert, key = cell.identity_files(router_instance_name(host.name))
    tls = TlsConfig(
        root_ca_certificate=ca,
        listen_certificate=cert,
        listen_private_key=key,
        connect_certificate=cert,
        connect_private_key=key,
        enable_mtls=True,
    )
    return msgspec.structs.replace(
        bus, multicast_scouting=False, tls=tls, access_control=cell_access_control(cell, host.name)
    )
