"""A headless Chromium driven over the DevTools protocol (no downloaded browsers, no
node packages): open a page, evaluate JavaScript in it, take a screenshot."""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path
from types import TracebackType
from typing import Any

from tornado.ioloop import IOLoop
from tornado.websocket import WebSocketClientConnection, websocket_connect

__all__ = ["CHROMIUM", "HeadlessChromium"]

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


class HeadlessChromium:
    """Debian's Chromium, headless, with software WebGL (SwiftShader).

    Args:
        port: Its DevTools port.
        width: Window width, px.
        height: Window height, px.
    """

    def __init__(self, port: int, width: int = 1024, height: int = 768) -> None:
        if CHROMIUM is None:
            raise RuntimeError("chromium is not installed (apt package 'chromium')")
        self.port = port
        self._profile = tempfile.TemporaryDirectory()
        self.proc = subprocess.Popen(
            [
                CHROMIUM,
                "--headless=new",
                "--no-sandbox",
                "--disable-gpu-sandbox",
                "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader",
                f"--remote-debugging-port={port}",
                "--remote-allow-origins=*",
                f"--user-data-dir={self._profile.name}",
                f"--window-size={width},{height}",
                "about:blank",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        self._loop = IOLoop()
        self._ws: WebSocketClientConnection | None = None
        self._id = 0

    def __enter__(self) -> HeadlessChromium:
        deadline = time.monotonic() + 30
        page = None
        while page is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/json", timeout=2) as r:
                    targets = json.loads(r.read())
                page = next(t for t in targets if t.get("type") == "page")
            except (OSError, StopIteration, ValueError):
                if time.monotonic() > deadline:
                    raise RuntimeError("chromium's DevTools did not come up in 30 s") from None
                time.sleep(0.2)
        url = page["webSocketDebuggerUrl"]
        self._ws = self._loop.run_sync(
            lambda: websocket_connect(url, max_message_size=64 * 1024 * 1024)
        )
        return self

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._ws is not None:
            self._ws.close()
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        self._loop.close()
        # Chromium's helper processes can outlive the browser by a moment and still write
        # into the profile ("Directory not empty" on removal): try again, then let it go.
        for _ in range(10):
            try:
                self._profile.cleanup()
                return
            except OSError:
                time.sleep(0.2)
        shutil.rmtree(self._profile.name, ignore_errors=True)

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        """One DevTools command; its result."""
        assert self._ws is not None
        self._id += 1
        ident = self._id
        ws = self._ws

        async def go() -> dict[str, Any]:
            await ws.write_message(json.dumps({"id": ident, "method": method, "params": params}))
            while True:
                raw = await ws.read_message()
                if raw is None:
                    raise RuntimeError("chromium closed the DevTools connection")
                msg = json.loads(raw)
                if msg.get("id") == ident:
                    if "error" in msg:
                        raise RuntimeError(f"{method}: {msg['error']}")
                    result: dict[str, Any] = msg.get("result", {})
                    return result

        return self._loop.run_sync(go, timeout=60)

    def open(self, url: str) -> None:
        """Navigate to ``url``."""
        self.call("Page.enable")
        self.call("Page.navigate", url=url)

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression in the page."""
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"javascript failed: {r['exceptionDetails']}")
        return r["result"].get("value")

    def screenshot(self, path: Path) -> bytes:
        """A PNG of the page, written to ``path``."""
        png = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(png)
        return png
