"""Robot drivers by name: the ``hricell.drivers`` entry points.

A separate package adds a driver by declaring an entry point in that group, its name
the driver's (what a cell config's ``driver = "..."`` selects), its value the
:class:`~services.robot.driver.RobotDriver` subclass; the built-in ``sim_bus``
registers the same way (pyproject.toml). Only the driver a cell uses is imported (a
driver's own dependencies, a vendor library, need not be installed for the others).
A source tree that is not installed falls back to the built-ins.
"""

from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points

from services.registry import PluginError
from services.robot.driver import RobotDriver

__all__ = ["DRIVER_GROUP", "UnknownDriverError", "driver_class", "known_drivers"]

#: The entry-point group robot drivers are registered under.
DRIVER_GROUP = "hricell.drivers"

_BUILTIN = {
    "sim_bus": "services.robot.driver:SimBusDriver",
    "ur_rtde": "services.robot.ur_rtde_driver:UrRtdeDriver",
}


class UnknownDriverError(ValueError):
    """``driver`` names no registered driver.

    Attributes:
        driver: The name asked for.
        known: The registered names.
    """

    def __init__(self, driver: str, known: tuple[str, ...]) -> None:
        self.driver, self.known = driver, known
        names = ", ".join(known)
        super().__init__(f"driver = {driver!r} is not a registered driver; known: {names}")


def _entry_points() -> dict[str, EntryPoint]:
    found = {ep.name: ep for ep in entry_points(group=DRIVER_GROUP)}
    if not found:
        found = {n: EntryPoint(n, v, DRIVER_GROUP) for n, v in _BUILTIN.items()}
    return found


def known_drivers() -> tuple[str, ...]:
    """The registered driver names, sorted (nothing is imported)."""
    return tuple(sorted(_entry_points()))


def driver_class(name: str) -> type[RobotDriver]:
    """The driver class registered as ``name`` (imported now).

    Raises:
        UnknownDriverError: None is registered under that name.
        PluginError: Its entry point does not load or is not a driver.
    """
    eps = _entry_points()
    if name not in eps:
        raise UnknownDriverError(name, known_drivers())
    try:
        cls = eps[name].load()
    except Exception as exc:  # a broken plug-in must say which one it is
        raise PluginError(DRIVER_GROUP, name, f"{eps[name].value} does not load: {exc}") from exc
    if not (isinstance(cls, type) and issubclass(cls, RobotDriver)):
        raise PluginError(DRIVER_GROUP, name, f"{eps[name].value} is {cls!r}, not a RobotDriver")
    return cls
