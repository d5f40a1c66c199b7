"""The safety supervisor service: speed and separation monitoring on the bus."""

from services.safety_supervisor.core import SupervisorCore, SupervisorSettings

__all__ = ["SupervisorCore", "SupervisorSettings"]
