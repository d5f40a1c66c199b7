"""The demo's cell config, made for one run: the chosen scenario's file with its paths
made absolute, the outputs pointed into the run's folder, and the viewer added if
asked. Written as TOML into that folder, so every service process reads the same file.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

from bus.errors import ConfigError

__all__ = ["SCENARIOS", "demo_config", "to_toml"]

#: Scenario name -> config file (in the configs folder).
SCENARIOS = {"assembly": "demo.toml", "two_people": "demo_two_people.toml"}

#: Setting names whose values are paths relative to the config file.
_PATH_KEYS = {"robot", "config", "file", "recording", "out", "session_file"}


def _absolute(table: dict[str, Any], base: Path) -> None:
    for key, value in table.items():
        if key in _PATH_KEYS and isinstance(value, str) and value and not Path(value).is_absolute():
            table[key] = str((base / value).resolve())
        elif isinstance(value, dict):
            _absolute(value, base)
        elif isinstance(value, list):
            for item in value:
                if isinstance(item, dict):
                    _absolute(item, base)


def demo_config(config: Path, out_dir: Path, viewer: bool, path: Path | None = None) -> Path:
    """Write the cell config of one run of ``config`` whose outputs go into ``out_dir``;
    its path.

    Args:
        config: The scenario's config.
        out_dir: The run's folder (the recording, the AR session).
        viewer: Also run the 3D viewer.
        path: Where to write it (default ``out_dir/cell.toml``; the demo writes it
            elsewhere first, so that a config it refuses leaves the last run alone).

    Raises:
        ConfigError: ``config`` is missing or not TOML.
    """
    try:
        doc = tomllib.loads(config.read_text())
    except FileNotFoundError:
        raise ConfigError(str(config), "", "no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(config), "", f"not TOML: {exc}") from None
    services = doc.get("services", {})
    for svc in services.values():
        if isinstance(svc, dict):
            _absolute(svc, config.parent.resolve())
    out = out_dir.resolve()
    if "recorder" in services:
        services["recorder"]["out"] = str(out / "recording.mcap")
        services["recorder"]["overwrite"] = True
    for svc in services.values():
        if isinstance(svc, dict) and svc.get("kind") == "ar_overlay" and "session_file" in svc:
            svc["session_file"] = str(out / "ar_session.json")
    hosts = doc.get("hosts", [])
    if viewer and hosts and "viewer" in services:
        if "viewer" not in hosts[0]["services"]:
            hosts[0]["services"].append("viewer")
    elif "viewer" in services and not any("viewer" in h.get("services", []) for h in hosts):
        del services["viewer"]  # not run: not configured
    path = out / "cell.toml" if path is None else path
    path.write_text(
        f"# Written by hricell demo from {config} for the run in this folder.\n" + to_toml(doc)
    )
    return path


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def to_toml(doc: dict[str, Any], prefix: str = "") -> str:
    """A TOML document for plain data (tables, arrays of tables, scalars, arrays)."""
    lines: list[str] = []
    tables: list[tuple[str, dict[str, Any]]] = []
    arrays: list[tuple[str, list[dict[str, Any]]]] = []
    for key, v in doc.items():
        name = f"{prefix}.{key}" if prefix else key
        if isinstance(v, dict):
            tables.append((name, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            arrays.append((name, v))
        else:
            lines.append(f"{key} = {_value(v)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for name, t in tables:
        out += f"\n[{name}]\n" + to_toml(t, name)
    for name, items in arrays:
        for item in items:
            out += f"\n[[{name}]]\n" + to_toml(item, name)
    return out
