"""The emulator's RTDE server: a TCP listener on the controller's RTDE port (30004)
speaking the published protocol (:mod:`tools.ur_emulator.rtde`) to any number of
clients, each with its own recipes, and the clock that steps the controller."""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
import time

from tools.ur_emulator.controller import EmulatedUr
from tools.ur_emulator.rtde import (
    FORMATS,
    Cmd,
    ProtocolError,
    input_type,
    output_type,
    packet,
    read_packet,
)

__all__ = ["RTDE_PORT", "RtdeServer"]

RTDE_PORT = 30004
#: The emulated controller version (an e-Series, 5.x: RTDE at up to 500 Hz).
CONTROLLER_VERSION = (5, 15, 0, 0)


class RtdeServer:
    """Serves one :class:`EmulatedUr` over RTDE.

    Args:
        robot: The emulated controller.
        host: Address to listen on (any loopback 127.x.y.z keeps tests apart: ur_rtde
            always connects to port 30004).
        port: The RTDE port.
        rate_hz: The controller's cycle (e-Series: 500 Hz).
    """

    def __init__(
        self,
        robot: EmulatedUr,
        host: str = "127.0.0.1",
        port: int = RTDE_PORT,
        rate_hz: float = 500.0,
    ) -> None:
        self.robot, self.host, self.port, self.rate_hz = robot, host, port, rate_hz
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._socks: list[socket.socket] = []
        self._claims: dict[str, int] = {}  # input variable -> connection holding it
        self._lock = threading.Lock()
        self.packages_in = 0
        self.packages_out = 0
        self.refused = 0
        self._listener: socket.socket | None = None

    def start(self) -> RtdeServer:
        """Listen and start the controller's clock."""
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((self.host, self.port))
        s.listen(8)
        s.settimeout(0.2)
        self._listener = s
        for target in (self._accept, self._clock):
            t = threading.Thread(target=target, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def stop(self) -> None:
        """Close every connection and the listener."""
        self._stop.set()
        for sock in [*self._socks, *([self._listener] if self._listener else [])]:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()
        for t in self._threads:
            t.join(2)

    def __enter__(self) -> RtdeServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _clock(self) -> None:
        period = 1.0 / self.rate_hz
        last = time.monotonic()
        while not self._stop.is_set():
            time.sleep(period)
            now = time.monotonic()
            self.robot.step(now - last)
            last = now

    def _accept(self) -> None:
        assert self._listener is not None
        conn_id = 0
        while not self._stop.is_set():
            try:
                sock, _ = self._listener.accept()
            except (TimeoutError, OSError):
                continue
            conn_id += 1
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._socks.append(sock)
            t = threading.Thread(target=self._serve, args=(sock, conn_id), daemon=True)
            t.start()
            self._threads.append(t)

    def _serve(self, sock: socket.socket, conn: int) -> None:
        """One client: its handshake, recipes and input packages."""
        send_lock = threading.Lock()
        outputs: dict[int, tuple[list[str], list[str], float]] = {}
        inputs: dict[int, tuple[list[str], list[str]]] = {}
        streaming = threading.Event()
        next_id = 1

        def send(cmd: int, payload: bytes = b"") -> None:
            with send_lock:
                sock.sendall(packet(cmd, payload))

        def stream() -> None:
            while not self._stop.is_set():
                if not streaming.wait(0.1) or not outputs:
                    continue
                rid, (names, types, freq) = max(outputs.items())
                with self.robot.lock:
                    values = [self.robot.output(n) for n in names]
                body = b"".join(
                    struct.pack(">" + FORMATS[t], *(v if isinstance(v, tuple) else (v,)))
                    for v, t in zip(values, types, strict=True)
                )
                try:
                    send(Cmd.DATA_PACKAGE, bytes([rid]) + body)
                except OSError:
                    return
                self.packages_out += 1
                time.sleep(1.0 / min(freq, self.rate_hz))

        sender = threading.Thread(target=stream, daemon=True)
        sender.start()
        try:
            while not self._stop.is_set():
                cmd, payload = read_packet(sock)
                if cmd == Cmd.REQUEST_PROTOCOL_VERSION:
                    (version,) = struct.unpack(">H", payload[:2])
                    send(cmd, bytes([1 if version in (1, 2) else 0]))
                elif cmd == Cmd.GET_URCONTROL_VERSION:
                    send(cmd, struct.pack(">IIII", *CONTROLLER_VERSION))
                elif cmd == Cmd.SETUP_OUTPUTS:
                    (freq,) = struct.unpack(">d", payload[:8])
                    names = [n for n in payload[8:].decode().split(",") if n]
                    types = [output_type(n) for n in names]
                    ok = "NOT_FOUND" not in types and 0 < freq <= self.rate_hz
                    rid = next_id if ok else 0
                    if ok:
                        outputs[rid] = (names, types, freq)
                        next_id += 1
                    send(cmd, bytes([rid]) + ",".join(types).encode())
                elif cmd == Cmd.SETUP_INPUTS:
                    names = [n for n in payload.decode().split(",") if n]
                    with self._lock:
                        types = [
                            "IN_USE" if self._claims.get(n, conn) != conn else input_type(n)
                            for n in names
                        ]
                        ok = not {"NOT_FOUND", "IN_USE"} & set(types)
                        if ok:
                            for n in names:
                                self._claims[n] = conn
                    rid = next_id if ok else 0
                    if ok:
                        inputs[rid] = (names, types)
                        next_id += 1
                    send(cmd, bytes([rid]) + ",".join(types).encode())
                elif cmd == Cmd.START:
                    streaming.set()
                    send(cmd, b"\x01")
                elif cmd == Cmd.PAUSE:
                    streaming.clear()
                    send(cmd, b"\x01")
                elif cmd == Cmd.DATA_PACKAGE:
                    self._take_inputs(inputs, payload)
                else:
                    self.refused += 1
        except (EOFError, OSError, ProtocolError):
            pass
        finally:
            streaming.clear()
            with self._lock:
                self._claims = {n: c for n, c in self._claims.items() if c != conn}
            sock.close()

    def _take_inputs(self, inputs: dict[int, tuple[list[str], list[str]]], payload: bytes) -> None:
        if not payload or payload[0] not in inputs:
            self.refused += 1
            return
        names, types = inputs[payload[0]]
        fmt = ">" + "".join(FORMATS[t] for t in types)
        try:
            flat = struct.unpack(fmt, payload[1:])
        except struct.error:
            self.refused += 1
            return
        self.packages_in += 1
        values: dict[str, float] = {}
        i = 0
        for n, t in zip(names, types, strict=True):
            width = int(FORMATS[t][0]) if FORMATS[t][0].isdigit() else 1
            values[n] = flat[i] if width == 1 else flat[i : i + width]  # type: ignore[assignment]
            i += width
        self.robot.set_inputs(values)
