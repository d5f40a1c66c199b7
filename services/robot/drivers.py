"""Robot drivers by name: the ``hricell.drivers`` entry points.

A separate package adds a driver by declaring an entry point in that group, its name
the driver's (what a cell config's ``driver = "..."`` selects), its value the
:class:`~services.robot.driver.RobotDriver` subclass; the built-in ``sim_bus``
registers the same way (pyproject.toml). Only the driver a cell uses is imported (a
driver's own dependencies, a vendor library, need not be installed for the others).
A source tree that is not installed falls back to the built-ins.
"""

from __future__ import annotations

from services.registry import UnknownPluginError, load_plugin, plugin_names
from services.robot.driver import RobotDriver

__all__ = ["DRIVER_GROUP", "UnknownDriverError", "driver_class", "known_drivers"]

#: The entry-point group robot drivers are registered under.
DRIVER_GROUP = "hricell.drivers"

_BUILTIN = {
    "sim_bus": "services.robot.driver:SimBusDriver",
    "ur_rtde": "services.robot.ur_rtde_driver:UrRtdeDriver",
}


class UnknownDriverError(UnknownPluginError):
    """``driver`` names no registered driver (``known``: the registered names)."""

    def __init__(self, driver: str, known: tuple[str, ...]) -> None:
        super().__init__("driver", driver, known)
        self.driver = driver


def known_drivers() -> tuple[str, ...]:
    """The registered driver names, sorted (nothing is imported)."""
    return plugin_names(DRIVER_GROUP, _BUILTIN)


def driver_class(name: str) -> type[RobotDriver]:
    """The driver class registered as ``name`` (imported now).

    Raises:
        UnknownDriverError: None is registered under that name.
        PluginError: Its entry point does not load or is not a driver.
    """
    if name not in known_drivers():
        raise UnknownDriverError(name, known_drivers())
    cls: type[RobotDriver] = load_plugin(DRIVER_GROUP, _BUILTIN, "driver", name, RobotDriver)
    return cls
