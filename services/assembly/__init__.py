"""The assembly program: real parts from the table into the fixture, through the event handler."""

from services.assembly.core import AssemblyCore, AssemblySettings

__all__ = ["AssemblyCore", "AssemblySettings"]
