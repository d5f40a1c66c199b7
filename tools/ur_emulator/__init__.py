"""An emulated Universal Robots controller on the RTDE protocol, and the hricell robot
program on it (docs/ur.md): for the UR driver's tests and for trying a UR cell without
hardware (``hricell ur-emulator``)."""

from tools.ur_emulator.controller import EmulatedUr, RuntimeState
from tools.ur_emulator.server import RTDE_PORT, RtdeServer

__all__ = ["RTDE_PORT", "EmulatedUr", "RtdeServer", "RuntimeState"]
