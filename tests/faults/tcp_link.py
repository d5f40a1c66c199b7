"""A TCP proxy between two routers that can be cut and restored (partition tests)."""

from __future__ import annotations

import contextlib
import socket
import threading


class TcpLink:
    """A TCP proxy between two routers that can be cut and restored.

    A cut closes every proxied connection and refuses new ones (they are accepted
    and closed at once) until :meth:`restore`; a silent cut closes nothing but stops
    forwarding (the bytes wait, as behind a pulled cable, until the restore or until
    zenoh's lease gives up on the link).

    Args:
        upstream_port: The port on 127.0.0.1 connections are forwarded to.
    """

    def __init__(self, upstream_port: int) -> None:
        self._upstream = ("127.0.0.1", upstream_port)
        self._server = socket.create_server(("127.0.0.1", 0))
        self.port: int = self._server.getsockname()[1]
        self._lock = threading.Lock()
        self._open: list[socket.socket] = []
        self._cut = False
        self._flowing = threading.Event()
        self._flowing.set()
        self.connections = 0
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                downstream, _ = self._server.accept()
            except OSError:
                return  # closed
            if self._cut:
                downstream.close()
                continue
            try:
                upstream = socket.create_connection(self._upstream, timeout=2.0)
            except OSError:
                downstream.close()
                continue
            upstream.settimeout(None)
            with self._lock:
                self._open += [downstream, upstream]
                self.connections += 1
            for a, b in ((downstream, upstream), (upstream, downstream)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                self._flowing.wait()
                dst.sendall(data)
        except OSError:
            pass
        self._close(src, dst)

    @staticmethod
    def _close(*socks: socket.socket) -> None:
        for s in socks:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()

    def cut(self, silent: bool = False) -> None:
        """Close every connection and refuse new ones (``silent``: just stop forwarding)."""
        if silent:
            self._flowing.clear()
            return
        self._cut = True
        with self._lock:
            socks, self._open = self._open, []
        self._close(*socks)

    def restore(self) -> None:
        """Accept and forward connections again."""
        self._cut = False
        self._flowing.set()

    def close(self) -> None:
        self.restore()
        self.cut()
        self._server.close()
