"""The routers' zenoh access control, generated from the cell config.

Every identity of the cell (each service instance, each host's router, the
operator's tools) is a certificate common name. The generated policy is
*allow-only over a default deny* because zenoh merges the rules of every subject
a remote matches and a matching deny beats any allow: "everyone but the
supervisor" cannot be written as a deny next to an allow. So:

- every identity may subscribe to the cell's keys and receive what is published;
- every identity may publish the streams of :data:`bus.keys.STREAMS` that are not
  protected (a key outside the scheme is refused);
- a protected stream (:data:`PROTECTED`) may be published only by the instances of
  the kinds listed for it;
- a stream keyed by its publisher's name (:data:`OWN_NAME`: the heartbeats) may be
  published by each instance on its own name only (and by the kinds listed for it
  in :data:`PROTECTED`, under any name);
- other hosts' routers may forward anything in the cell (each router enforces the
  policy for its own clients: routers trust each other); a router does not accept its
  own certificate as a router's, so a cell of one router has no forwarding subject;
- a remote that matches no subject (a certificate of the cell CA with an unknown
  name) may do nothing.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import get_args

from bus.config import AccessControl, AclMessage, AclPolicy, AclRule, AclSubject
from bus.keys import STREAMS, cell_prefix
from services.cellconfig import OPERATOR_IDENTITY, CellConfig, router_instance_name

__all__ = [
    "CAMERA_KINDS",
    "OWN_NAME",
    "PROTECTED",
    "cell_access_control",
    "publishers_of",
    "ros2_identities",
]

#: Kinds that produce camera images: real cameras, the simulator, a replay standing in,
#: the ROS 2 bridge (a ROS camera driver's images, when its config maps them in).
CAMERA_KINDS = ("camera", "sim", "replay", "ros2_bridge")

#: Streams (``bus.keys`` patterns) only instances of these kinds may publish. The
#: actuation path: the supervisor's override, the event handler's validated robot
#: commands, the software robot's driver stream to the controller; the supervisor's
#: own inputs (a member that could publish "nobody here" or a still robot would get
#: more speed); the camera streams, which every estimate of where people are starts
#: from; and the streams one service produces for others to act on (gestures, the
#: virtual and real parts, the robot's and the event handler's results, the health
#: summary), so a member cannot hand out a part or finish a move that never
#: happened. A replay stands in for any recorded producer. Left open: applications'
#: commands (``commands/<sender>``; the event handler validates them) and the AR
#: session's ``ar/command`` (operator tools) and heartbeats. ``robot/status`` is the
#: controller's (the simulator's): the software robot finishes moves by it.
PROTECTED: dict[str, tuple[str, ...]] = {
    "safety/speed_override": ("safety_supervisor",),
    "human/skeletons": ("skeleton", "skeleton_player", "replay"),
    "sim/truth/skeletons": ("sim", "replay"),
    # the ROS 2 bridge: a ROS-driven arm's joint states, when its config maps them in
    "robot/joint_state": ("sim", "robot", "replay", "ros2_bridge"),
    "robot/status": ("sim", "robot", "replay"),
    # the supervisor's input: a forged bound of zero would grant full speed
    "robot/motion_bound": ("robot", "replay"),
    "tracking/arm": ("arm_tracker", "replay"),
    "human/gestures": ("skeleton", "skeleton_player", "replay"),
    "ar/parts": ("ar_overlay", "replay"),
    "ar/events": ("ar_overlay", "replay"),
    "ar/real_parts": ("ar_overlay", "replay"),
    "robot/result": ("robot", "replay"),
    "commands/{sender}/result": ("event_handler", "replay"),
    "monitor/health": ("health_monitor", "replay"),
    "sim/truth/joint_state": ("sim", "replay"),
    "sim/truth/markers": ("sim", "replay"),
    "sim/truth/parts": ("sim", "replay"),
    "robot/command": ("event_handler",),
    "robot/driver/command": ("robot",),
    "robot/driver/override": ("robot",),
    "camera/{camera}/depth": CAMERA_KINDS,
    "camera/{camera}/rgb": CAMERA_KINDS,
    "camera/{camera}/rgb_jpeg": CAMERA_KINDS,
    "camera/{camera}/camera_info": CAMERA_KINDS,
    "camera/{camera}/points": CAMERA_KINDS,
    # The overlay is drawn by the AR node into the camera's namespace.
    "camera/{camera}/overlay_jpeg": ("ar_overlay",),
    # Each instance its own (OWN_NAME); a replay any recorded one.
    "health/{service}": ("replay",),
}

#: Streams whose name chunk is the publisher's own instance name: each instance may
#: publish its own only. A heartbeat in another's name could keep a hung service from
#: being restarted, or tell the event handler its robot restarted (it answers the move
#: in flight as lost).
OWN_NAME = ("health/{service}",)

_PUB: tuple[AclMessage, ...] = ("put", "delete")


def publishers_of(pattern: str) -> tuple[str, ...] | None:
    """Kinds that may publish the stream ``pattern``; ``None`` if every identity may.

    Every ``camera/...`` stream is protected, listed or not: a new camera stream
    is read-only until someone decides who writes it.
    """
    if pattern in PROTECTED:
        return PROTECTED[pattern]
    if pattern.startswith("camera/"):
        return CAMERA_KINDS
    return None


def _key_expr(prefix: str, pattern: str) -> str:
    return f"{prefix}/" + re.sub(r"\{[a-z_]+\}", "*", pattern)


#: What ROS 2 nodes and the bridge do in a ROS domain: rmw_zenoh's data, discovery
#: tokens, and the queries zenoh-ext's advanced publishers answer (``/tf_static``).
_ROS_MESSAGES: tuple[AclMessage, ...] = get_args(AclMessage)  # every kind zenoh filters


def ros2_identities(cell: CellConfig) -> dict[str, int]:
    """The identities ROS 2 nodes use in the cell (each ``ros2_bridge``'s
    ``ros_identity``), with their ROS domain."""
    out: dict[str, int] = {}
    for svc in cell.services.values():
        if svc.kind == "ros2_bridge" and svc.settings is not None:
            out[svc.settings.ros_identity] = svc.settings.domain_id
    return out


def _ros2_domains(
    cell: CellConfig,
    cn: Callable[[str], str],
    rules: list[AclRule],
    subjects: list[AclSubject],
    policies: list[AclPolicy],
) -> tuple[list[AclRule], list[AclSubject], list[AclPolicy]]:
    """Each ROS domain a bridge serves: the bridge and the ROS nodes' identity may do
    anything in the domain's keys (``<domain>/**``, its discovery tokens). Neither
    rule reaches the cell's keys: a ROS node writes a cell stream only through a
    bridge, and the bridge only the streams its kind may (:data:`PROTECTED`)."""
    bridges = {
        n: s for n, s in sorted(cell.services.items()) if s.kind == "ros2_bridge" and s.settings
    }
    for name, svc in bridges.items():
        d = svc.settings.domain_id
        rid = f"ros2_{name}"
        rules.append(
            AclRule(
                id=rid,
                permission="allow",
                messages=_ROS_MESSAGES,
                flows=("ingress", "egress"),
                # `**` does not match a chunk starting with `@` (zenoh's verbatim chunks)
                key_exprs=(f"{d}/**", f"{d}/**/@adv/**", f"@ros2_lv/{d}/**"),
            )
        )
        subjects.append(
            AclSubject(id=rid, cert_common_names=(cn(name), cn(svc.settings.ros_identity)))
        )
        policies.append(AclPolicy(id=rid, rules=(rid,), subjects=(rid,)))
    return rules, subjects, policies


def cell_access_control(cell: CellConfig, host: str | None = None) -> AccessControl:
    """The access control the router of ``host`` enforces (see the module docs).

    The routers it accepts forwarding from are the *other* hosts' (none in a cell of
    one router): zenoh cannot tell a router's link from a client session holding the
    same certificate, so a process that reads this host's router key must not be able
    to publish as a router here. With several hosts, another host's router still
    takes it (give the router an OS user of its own: ``[security] users``).

    Args:
        cell: The cell.
        host: The host whose router enforces it; ``None``: every router's forwarding
            accepted (what the cell's routers accept between them, for checks).
    """
    assert cell.security is not None, "cell_access_control needs a [security] section"
    sec, cell_id = cell.security, cell.cell.id
    prefix = cell_prefix(cell_id)

    def cn(identity: str) -> str:
        return sec.common_name(cell_id, identity)

    everyone = (*(cn(n) for n in sorted(cell.services)), cn(OPERATOR_IDENTITY))
    own = None if host is None else router_instance_name(host)
    routers = tuple(
        cn(n) for n, s in sorted(cell.services.items()) if s.kind == "router" and n != own
    )
    open_streams = tuple(
        _key_expr(prefix, s.pattern) for s in STREAMS if publishers_of(s.pattern) is None
    )
    rules = [
        AclRule(
            id="subscribe",
            permission="allow",
            messages=("declare_subscriber",),
            flows=("ingress", "egress"),
            key_exprs=(f"{prefix}/**",),
        ),
        AclRule(
            id="receive",
            permission="allow",
            messages=_PUB,
            flows=("egress",),
            key_exprs=(f"{prefix}/**",),
        ),
        AclRule(
            id="publish",
            permission="allow",
            messages=_PUB,
            flows=("ingress",),
            key_exprs=open_streams,
        ),
    ]
    subjects = [AclSubject(id="cell", cert_common_names=everyone)]
    policies = [AclPolicy(id="cell", rules=("subscribe", "receive", "publish"), subjects=("cell",))]
    if routers:
        rules.append(
            AclRule(
                id="forward",
                permission="allow",
                messages=_PUB,
                flows=("ingress",),
                key_exprs=(f"{prefix}/**",),
            )
        )
        subjects.append(AclSubject(id="routers", cert_common_names=routers))
        policies.append(AclPolicy(id="routers", rules=("forward",), subjects=("routers",)))
    kinds = sorted({k for s in STREAMS if (ks := publishers_of(s.pattern)) for k in ks})
    for kind in kinds:
        keys = tuple(
            _key_expr(prefix, s.pattern)
            for s in STREAMS
            if kind in (publishers_of(s.pattern) or ())
        )
        names = tuple(cn(n) for n, s in sorted(cell.services.items()) if s.kind == kind)
        if not names:
            continue  # no instance of the kind in this cell: nobody publishes its streams
        rules.append(
            AclRule(
                id=f"publish_as_{kind}",
                permission="allow",
                messages=_PUB,
                flows=("ingress",),
                key_exprs=keys,
            )
        )
        subjects.append(AclSubject(id=f"kind_{kind}", cert_common_names=names))
        policies.append(
            AclPolicy(id=f"kind_{kind}", rules=(f"publish_as_{kind}",), subjects=(f"kind_{kind}",))
        )
    rules, subjects, policies = _ros2_domains(cell, cn, rules, subjects, policies)
    for pattern in OWN_NAME:
        for name in sorted(cell.services):
            key = _key_expr(prefix, re.sub(r"\{[a-z_]+\}", name, pattern))
            rid = f"own_{name}_{pattern.split('/')[0]}"
            rules.append(
                AclRule(
                    id=rid, permission="allow", messages=_PUB, flows=("ingress",), key_exprs=(key,)
                )
            )
            subjects.append(AclSubject(id=rid, cert_common_names=(cn(name),)))
            policies.append(AclPolicy(id=rid, rules=(rid,), subjects=(rid,)))
    return AccessControl(
        default_permission="deny",
        rules=tuple(rules),
        subjects=tuple(subjects),
        policies=tuple(policies),
    )
