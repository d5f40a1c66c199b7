"""Load every file a host's services refer to before any of them starts.

A cell config names other files: each service's robot description, the supervisor's
safety config, the arm tracker's calibration files. A broken one would otherwise be
found by the service as it starts, after the router and other services are up (and
a safety-critical service would then be restarted in a loop). The launcher calls
:func:`preflight` first, so a broken file is one ``file:field: problem`` line, exit
code 2, and nothing started.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from functools import partial
from pathlib import Path
from typing import Any

from bus import ConfigError, HricellError
from services.cellconfig import CellConfig

__all__ = ["preflight"]


def _check(cell_file: str, where: str, load: Callable[[], Any]) -> None:
    """Run ``load``; its error names the broken file first, then who refers to it."""
    by = f"(referred to by {where} in {cell_file})"
    try:
        load()
    except ConfigError as exc:
        raise ConfigError(exc.file, exc.field, f"{exc.problem} {by}") from None
    except HricellError as exc:
        raise ConfigError(cell_file, where, str(exc)) from None
    except OSError as exc:
        raise ConfigError(cell_file, where, f"cannot read: {exc}") from None


def preflight(cell: CellConfig, config_dir: Path, names: Collection[str]) -> None:
    """Load the files the services ``names`` of ``cell`` refer to.

    Args:
        cell: The cell config.
        config_dir: Folder its relative paths resolve against.
        names: Service instance names (those of the hosts being launched).

    Raises:
        ConfigError: The broken file's own ``file:field: problem``, then which field of
            the cell config refers to it.
    """
    from kinematics import load_robot_config
    from safety import load_safety_config

    def resolve(path: str) -> Path:
        p = Path(path)
        return p if p.is_absolute() else config_dir / p

    cell_file = cell.path
    for name in names:
        svc = cell.services[name]
        s = svc.settings
        robot = getattr(s, "robot", None)
        if isinstance(robot, str) and robot:
            _check(cell_file, f"services.{name}.robot", partial(load_robot_config, resolve(robot)))
        if svc.kind == "safety_supervisor":
            where = f"services.{name}.config"
            _check(cell_file, where, partial(load_safety_config, resolve(s.config)))
        if svc.kind == "arm_tracker":
            from services.arm_tracker.cameras import tracker_camera_from_files

            files = {f.camera: f for f in s.calibration}
            for i, cam in enumerate(s.cameras):
                where = (
                    f"services.{name}.calibration[{cam.name}]"
                    if cam.name in files
                    else f"services.{name}.cameras[{i}]"
                )
                load = partial(tracker_camera_from_files, cam, files.get(cam.name), resolve)
                _check(cell_file, where, load)
