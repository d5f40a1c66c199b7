"""The software robot: executes prioritised commands on a robot driver under the speed
override (``services/robot``; the interface for real controllers in
``docs/robot-interface.md``)."""

from services.robot.core import RobotCore, RobotSettings
from services.robot.driver import DriverFeedback, DriverMove, RobotDriver, SimBusDriver

__all__ = [
    "DriverFeedback",
    "DriverMove",
    "RobotCore",
    "RobotDriver",
    "RobotSettings",
    "SimBusDriver",
]
