"""The cell config most tests launch: one host, its router, a few services."""

from __future__ import annotations

import json
import textwrap
from collections.abc import Mapping

__all__ = ["cell_toml", "robot_cell_services"]


def cell_toml(
    cell_id: str,
    endpoint: str,
    services: Mapping[str, str] | None = None,
    *,
    host: str = "a",
    heartbeat_period_s: float | None = None,
    launcher: str = "",
) -> str:
    """The TOML of a cell of one host whose router listens on ``endpoint`` and which runs
    every service of ``services``.

    Cells that are the point of a test (a config mistake, ``[security]``, several
    hosts) are written out by hand in their tests instead.

    Args:
        cell_id: ``[cell] id``.
        endpoint: What the host's router listens on (``tcp/127.0.0.1:PORT``); its
            services connect there.
        services: Instance name -> the body of its ``[services.NAME]`` table (TOML
            lines, indentation ignored; its own sub-tables by their full names, e.g.
            ``[services.sim.controller]``), in the order the host runs them.
        host: The host's name (``hricell launch --host``).
        heartbeat_period_s: ``[launcher] heartbeat_period_s``; the default when None.
        launcher: Further lines of ``[launcher]`` (its sub-tables, such as
            ``[launcher.restart]``, after its own keys).

    Returns:
        The config's text, for ``write_config`` or ``Path.write_text``.
    """
    services = services or {}
    parts = [f"[cell]\nid = {json.dumps(cell_id)}\n"]
    launcher_lines = textwrap.dedent(launcher).strip()
    if heartbeat_period_s is not None or launcher_lines:
        table = "[launcher]\n"
        if heartbeat_period_s is not None:
            table += f"heartbeat_period_s = {heartbeat_period_s}\n"
        parts.append(table + (launcher_lines + "\n" if launcher_lines else ""))
    runs = f"services = {json.dumps(list(services))}\n" if services else ""
    parts.append(
        f"[[hosts]]\nname = {json.dumps(host)}\n{runs}"
        f"[hosts.router]\nlisten = [{json.dumps(endpoint)}]\n"
    )
    for name, body in services.items():
        table = textwrap.dedent(body).strip()
        parts.append(f"[services.{name}]\n" + (table + "\n" if table else ""))
    return "\n".join(parts)


def robot_cell_services(robot_lines: str = "") -> dict[str, str]:
    """A robot cell without a supervisor: the simulator taking moves from the bus, the
    software robot (overrides not required; ``robot_lines`` added to its table) and
    the event handler with the senders ``operator`` (operator) and ``assembly``
    (program), all on ``robots/arm.toml`` (``conftest.copy_robot``)."""
    return {
        "sim": """
            robot = "robots/arm.toml"
            command_source = "bus"
            override_stream = "robot/driver/override"
            cameras = []
        """,
        "robot": """
            kind = "robot"
            robot = "robots/arm.toml"
            require_override = false   # no supervisor in this cell
        """
        + textwrap.dedent(robot_lines),
        "events": """
            kind = "event_handler"
            robot = "robots/arm.toml"
            [services.events.senders]
            operator = "operator"
            assembly = "program"
        """,
    }
