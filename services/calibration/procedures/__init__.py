"""Calibration procedures as pure cores: messages in (``add``), a calibration out (``solve``).

The same objects run offline (messages read from an MCAP recording,
:mod:`tools.calibrate.offline`) and online (messages from the bus,
:mod:`services.calibration.node`). Each names the streams it reads relative to
the cell (``camera/<name>/rgb``, ``robot/joint_state``). A frame that cannot be
used (no board in it, the robot moving) is counted with the reason, never raised;
input that makes the whole procedure meaningless (an image whose size disagrees
with its camera_info, joint states without the robot's joints) raises
:class:`CalibrationError` naming the stream.
"""

from services.calibration.procedures.camera_robot import CameraRobotProcedure, MarkerObservation
from services.calibration.procedures.hand_eye import HandEyeProcedure
from services.calibration.procedures.procedure import Procedure, Solution
from services.calibration.procedures.registration import RegistrationProcedure

__all__ = [
    "CameraRobotProcedure",
    "HandEyeProcedure",
    "MarkerObservation",
    "Procedure",
    "RegistrationProcedure",
    "Solution",
]
