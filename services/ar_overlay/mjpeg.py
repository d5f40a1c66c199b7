"""The overlay served live on loopback as MJPEG (``mjpeg_port``): a browser or a video
player shows the newest frame, whatever the bus does."""

from __future__ import annotations

import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

__all__ = ["MjpegServer"]


class MjpegServer:
    """The newest overlay as an MJPEG stream on loopback (``/overlay.mjpg``, ``/``)."""

    def __init__(self, port: int) -> None:
        self.frame = b""
        self.cond = threading.Condition()
        owner = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: object) -> None:  # quiet
                pass

            def do_GET(self) -> None:
                if self.path == "/":
                    body = b'<html><body style="margin:0"><img src="/overlay.mjpg"></body></html>'
                    self.send_response(200)
                    self.send_header("Content-Type", "text/html")
                    self.end_headers()
                    self.wfile.write(body)
                    return
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                try:
                    while True:
                        with owner.cond:
                            owner.cond.wait(2.0)
                            jpeg = owner.frame
                        self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\n\r\n")
                        self.wfile.write(jpeg + b"\r\n")
                except (BrokenPipeError, ConnectionResetError):
                    return

        self.server = ThreadingHTTPServer(("127.0.0.1", port), Handler)
        self.server.daemon_threads = True
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def push(self, jpeg: bytes) -> None:
        """Make ``jpeg`` the newest frame and wake the streams."""
        with self.cond:
            self.frame = jpeg
            self.cond.notify_all()

    def close(self) -> None:
        """Stop serving."""
        self.server.shutdown()
