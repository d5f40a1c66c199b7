"""Bus configuration: how a process joins the cell's zenoh network."""

from __future__ import annotations

import json
import re
from typing import Annotated, Literal

import msgspec

__all__ = [
    "DEFAULT_PAYLOAD_LIMITS_B",
    "DEFAULT_ROUTER_ENDPOINT",
    "AccessControl",
    "AclMessage",
    "AclPolicy",
    "AclRule",
    "AclSubject",
    "BusConfig",
    "TlsConfig",
    "validate_endpoint",
]

#: Where a single-host cell's router listens unless the config says otherwise.
DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"

#: The largest payload a subscriber takes, per message schema ("*": every other one),
#: bytes. It is checked before decoding: a larger payload is refused and counted, so
#: a flood of huge messages costs no decoding and no memory. A 4K rgb8 frame's JSON
#: is 33 MB; a skeleton message of 512 KiB holds about 200 people (each about 10 ms
#: to decode and 10 ms of safety cycle per 200).
DEFAULT_PAYLOAD_LIMITS_B: dict[str, int] = {
    "*": 1 << 20,
    "foxglove.RawImage": 40 << 20,
    "foxglove.CompressedImage": 40 << 20,
    "foxglove.PointCloud": 4 << 20,
    "hricell.Skeletons": 512 << 10,
}

#: Messages from this size up go through the sender's shared-memory pool when sender
#: and receiver share a host (zenoh's ``transport_optimization``), bytes.
SHM_THRESHOLD_B = 64 << 10

_ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic|unixsock-stream)/[^\s]+$")


def validate_endpoint(endpoint: str) -> None:
    """Check the shape of a zenoh endpoint locator such as ``tcp/127.0.0.1:7447``.

    Raises:
        ValueError: The locator has no known protocol prefix.
    """
    if not _ENDPOINT_RE.match(endpoint):
        raise ValueError(
            f"endpoint {endpoint!r} is not a zenoh locator; "
            "expected PROTO/ADDRESS with PROTO one of tcp, udp, tls, quic, unixsock-stream"
        )


class TlsConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Paths of the PEM files a TLS link uses (mutual authentication)."""

    root_ca_certificate: str
    listen_certificate: str = ""
    listen_private_key: str = ""
    connect_certificate: str = ""
    connect_private_key: str = ""
    enable_mtls: bool = True


#: The message kinds zenoh 1.x access control filters (``AclMessage`` in zenoh-config).
AclMessage = Literal[
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
]


class _Acl(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    pass


class AclRule(_Acl, frozen=True, kw_only=True):
    """One rule of zenoh's ``access_control.rules``.

    Attributes:
        id: Unique among the rules.
        permission: ``allow`` or ``deny``. Within one subject a matching deny wins over
            any allow, so generated configs use allow rules only.
        messages: The message kinds it applies to.
        flows: ``ingress`` (into this node from the remote) and/or ``egress``.
        key_exprs: Key expressions it applies to (a rule matches a message whose key
            expression it includes).
    """

    id: str
    permission: Literal["allow", "deny"]
    messages: tuple[AclMessage, ...]
    flows: tuple[Literal["ingress", "egress"], ...]
    key_exprs: tuple[str, ...]


class AclSubject(_Acl, frozen=True, kw_only=True, omit_defaults=True):
    """One entry of ``access_control.subjects``: the remotes a policy applies to.

    An absent property is a wildcard; zenoh refuses an empty list (so empty ones are
    left out of the JSON).

    Attributes:
        id: Unique among the subjects.
        cert_common_names: Common names of the remote's TLS certificate (the
            client's needs mutual TLS on the listener).
        usernames: User names of user/password authentication.
        interfaces: Network interfaces of the link.
    """

    id: str
    cert_common_names: tuple[str, ...] = ()
    usernames: tuple[str, ...] = ()
    interfaces: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not (self.cert_common_names or self.usernames or self.interfaces):
            # A subject without properties matches every remote: never what we mean.
            raise ValueError(f"access control subject {self.id!r} names no remote")


class AclPolicy(_Acl, frozen=True, kw_only=True):
    """One entry of ``access_control.policies``: rules applied to subjects."""

    id: str
    rules: tuple[str, ...]
    subjects: tuple[str, ...]


class AccessControl(_Acl, frozen=True, kw_only=True):
    """zenoh 1.x ``access_control`` (see docs/security.md), normally generated from the
    cell's ``[security]`` section by ``services.runtime.access_control``.

    Attributes:
        enabled: Enforce the rules.
        default_permission: What a message no policy allows gets (and every message of a
            remote that matches no subject).
        rules: The rules.
        subjects: The subjects.
        policies: Which rules apply to which subjects.
    """

    enabled: bool = True
    default_permission: Literal["allow", "deny"] = "deny"
    rules: tuple[AclRule, ...]
    subjects: tuple[AclSubject, ...]
    policies: tuple[AclPolicy, ...]

    def __post_init__(self) -> None:
        rules = {r.id for r in self.rules}
        subjects = {s.id for s in self.subjects}
        if len(rules) != len(self.rules) or len(subjects) != len(self.subjects):
            raise ValueError("access control rule and subject ids must be unique")
        for p in self.policies:
            unknown = sorted((set(p.rules) - rules) | (set(p.subjects) - subjects))
            if unknown:
                raise ValueError(f"access control policy {p.id!r} names unknown ids {unknown}")


class BusConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How one process opens its zenoh session.

    Attributes:
        mode: ``peer`` (default; talks directly to other peers it learns of),
            ``client`` (all traffic through a router) or ``router``.
        connect: Endpoints to connect to, e.g. the host's router.
        listen: Endpoints to listen on. Peers listen on an ephemeral loopback
            port so that other peers on this machine can reach them directly.
        multicast_scouting: Off by default: multicast discovery would send
            traffic beyond loopback; cells name their endpoints instead.
        gossip_scouting: Let peers learn of each other through routers.
        queue_depth: Messages kept per subscribed key before the oldest is
            dropped (services want fresh data, not a backlog).
        tls: TLS material for ``tls/`` endpoints.
        access_control: zenoh access control (a router's, generated from the cell's
            ``[security]``; see docs/security.md).
        max_payload_bytes: Per message schema (``"*"`` for the rest), the largest
            payload a subscriber decodes; these entries replace those of
            :data:`DEFAULT_PAYLOAD_LIMITS_B`. The transport drops any message over
            twice the largest limit before it is even reassembled.
    """

    mode: Literal["peer", "client", "router"] = "peer"
    connect: tuple[str, ...] = (DEFAULT_ROUTER_ENDPOINT,)
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    multicast_scouting: bool = False
    gossip_scouting: bool = True
    queue_depth: Annotated[int, msgspec.Meta(ge=1, le=10_000)] = 4
    tls: TlsConfig | None = None
    access_control: AccessControl | None = None
    max_payload_bytes: dict[str, Annotated[int, msgspec.Meta(ge=1)]] = msgspec.field(
        default_factory=dict
    )

    def __post_init__(self) -> None:
        for endpoint in (*self.connect, *self.listen):
            validate_endpoint(endpoint)
        from bus.messages import ALL_MESSAGES

        for schema in self.max_payload_bytes:
            if schema != "*" and schema not in ALL_MESSAGES:
                raise ValueError(
                    f"max_payload_bytes: unknown schema {schema!r}; "
                    f"expected '*' or one of {', '.join(sorted(ALL_MESSAGES))}"
                )

    def payload_limit_bytes(self, schema: str) -> int:
        """The largest payload of ``schema`` a subscriber takes, bytes."""
        limit = self.max_payload_bytes.get(schema, DEFAULT_PAYLOAD_LIMITS_B.get(schema))
        if limit is None:
            limit = self.max_payload_bytes.get("*", DEFAULT_PAYLOAD_LIMITS_B["*"])
        return limit

    def transport_limit_bytes(self) -> int:
        """The largest message the transport reassembles: twice the largest limit."""
        return 2 * max(*DEFAULT_PAYLOAD_LIMITS_B.values(), *self.max_payload_bytes.values())

    def zenoh_json5(self) -> dict[str, str]:
        """The zenoh config entries (path -> JSON5 value) this config sets."""
        entries = {
            "mode": json.dumps(self.mode),
            "connect/endpoints": json.dumps(list(self.connect)),
            "listen/endpoints": json.dumps(list(self.listen)),
            "scouting/multicast/enabled": json.dumps(self.multicast_scouting),
            "scouting/gossip/enabled": json.dumps(self.gossip_scouting),
            # Keep the admin space and plugins off: nothing listens but the endpoints.
            "adminspace/enabled": "false",
            # Bounds the memory a flood of giant messages can take before a subscriber
            # sees (and refuses) them; zenoh drops a larger message itself.
            "transport/link/rx/max_message_size": json.dumps(self.transport_limit_bytes()),
            # Transmission queues, in batches per priority (zenoh's default is 2 each,
            # and a message that waits 1 ms for room is dropped). Under load the small
            # real-time and interactive messages (overrides, joint states, skeletons)
            # were dropped on the way to a busy recorder; deeper queues keep them, while
            # images (``data``) are still dropped rather than queued. A late override is
            # harmless: its receiver judges it by its stamp.
            # Every reader of a message sent through shared memory maps the sender's
            # whole pool; below the threshold a copy is cheaper than that mapping, so
            # only camera frames go through shared memory (zenoh's default is 3 KB).
            "transport/shared_memory/transport_optimization/message_size_threshold": (
                json.dumps(SHM_THRESHOLD_B)
            ),
            "transport/link/tx/queue/size": json.dumps(
                {
                    "control": 2,
                    "real_time": 16,  # zenoh allows at most 16
                    "interactive_high": 16,
                    "interactive_low": 4,
                    "data_high": 2,
                    "data": 2,
                    "data_low": 2,
                    "background": 2,
                }
            ),
        }
        if self.mode == "router":
            # Routers link hosts. A link that drops (a partition longer than the lease, a
            # reset) is retried for ever, at least every second, so a healed partition
            # is routed again within about a second rather than zenoh's default 4 s.
            entries["connect/timeout_ms"] = "-1"
            entries["connect/exit_on_failure"] = "false"
            entries["connect/retry"] = json.dumps(
                {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
            )
        if self.tls is not None:
            tls = {
                "root_ca_certificate": self.tls.root_ca_certificate,
                "enable_mtls": self.tls.enable_mtls,
            }
            for name in (
                "listen_certificate",
                "listen_private_key",
                "connect_certificate",
                "connect_private_key",
            ):
                value = getattr(self.tls, name)
                if value:
                    tls[name] = value
            entries["transport/link/tls"] = json.dumps(tls)
        if self.access_control is not None:
            entries["access_control"] = msgspec.json.encode(self.access_control).decode()
        return entries
