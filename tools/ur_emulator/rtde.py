"""The RTDE wire protocol as Universal Robots publish it ("Real-Time Data Exchange
(RTDE) Guide", protocol version 2), for the controller side of the emulator.

A packet is ``uint16 size`` (the whole packet, header included), ``uint8 type``, then
the payload, big-endian. The client asks for protocol version 2 (``V``), the
controller version (``v``), sets up an output recipe (``O``: a ``double`` frequency
and the variable names, comma-separated) and input recipes (``I``: names), each
answered with a recipe id and the variables' types (``NOT_FOUND`` for an unknown
one, ``IN_USE`` for an input another client holds), and starts (``S``) or pauses
(``P``) the output stream. Data packages (``U``) carry a recipe id and the values.
"""

from __future__ import annotations

import re
import socket
import struct
from enum import IntEnum

__all__ = [
    "FORMATS",
    "HEADER",
    "Cmd",
    "ProtocolError",
    "input_type",
    "output_type",
    "packet",
    "read_packet",
]

HEADER = struct.Struct(">HB")


class Cmd(IntEnum):
    """Packet types."""

    REQUEST_PROTOCOL_VERSION = 86  # V
    GET_URCONTROL_VERSION = 118  # v
    TEXT_MESSAGE = 77  # M
    DATA_PACKAGE = 85  # U
    SETUP_OUTPUTS = 79  # O
    SETUP_INPUTS = 73  # I
    START = 83  # S
    PAUSE = 80  # P


#: struct codes of the RTDE types.
FORMATS = {
    "DOUBLE": "d",
    "VECTOR6D": "6d",
    "VECTOR3D": "3d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
    "INT32": "i",
    "UINT32": "I",
    "UINT64": "Q",
    "UINT8": "B",
    "BOOL": "?",
}

_OUTPUTS = {
    "timestamp": "DOUBLE",
    "target_q": "VECTOR6D",
    "target_qd": "VECTOR6D",
    "actual_q": "VECTOR6D",
    "actual_qd": "VECTOR6D",
    "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE",
    "robot_mode": "INT32",
    "safety_mode": "INT32",
    "safety_status_bits": "UINT32",
    "robot_status_bits": "UINT32",
    "runtime_state": "UINT32",
}
_INPUTS = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
}
_REGISTER = re.compile(r"^(input|output)_(int|double)_register_(\d+)$")


def _register_type(name: str, side: str) -> str | None:
    m = _REGISTER.match(name)
    if m is None or int(m.group(3)) > 47:
        return None
    if m.group(1) != side and side == "input":
        return None
    return "INT32" if m.group(2) == "int" else "DOUBLE"


def output_type(name: str) -> str:
    """The RTDE type of output variable ``name`` (``NOT_FOUND`` if the emulator has
    none: it emulates the variables the hricell driver and ur_rtde use)."""
    return _OUTPUTS.get(name) or _register_type(name, "output") or _INPUTS.get(name) or "NOT_FOUND"


def input_type(name: str) -> str:
    """The RTDE type of input variable ``name`` (``NOT_FOUND`` if none)."""
    return _INPUTS.get(name) or _register_type(name, "input") or "NOT_FOUND"


class ProtocolError(Exception):
    """A packet the protocol does not allow (the connection is closed)."""


def packet(cmd: int, payload: bytes = b"") -> bytes:
    """One packet."""
    return HEADER.pack(HEADER.size + len(payload), cmd) + payload


def _read_exactly(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise EOFError("the client closed the connection")
        buf += chunk
    return bytes(buf)


def read_packet(sock: socket.socket) -> tuple[int, bytes]:
    """``(type, payload)`` of the next packet.

    Raises:
        EOFError: The client closed the connection.
        ProtocolError: A size shorter than the header.
    """
    size, cmd = HEADER.unpack(_read_exactly(sock, HEADER.size))
    if size < HEADER.size:
        raise ProtocolError(f"packet size {size} < header {HEADER.size}")
    return cmd, _read_exactly(sock, size - HEADER.size)
