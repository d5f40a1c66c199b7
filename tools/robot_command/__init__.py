"""``hricell command``: an operator's (or any sender's) robot commands from the shell."""

from tools.robot_command.core import EXIT, ResultWatch, build_command

__all__ = ["EXIT", "ResultWatch", "build_command"]
