"""The viewer's meshcat web server, bound to one address (loopback unless configured).

meshcat's own server (``meshcat.servers.zmqserver``, what ``meshcat.Visualizer()``
starts) serves its page with tornado's ``Application.listen(port)``, which binds
*every* interface, whatever host its URL names. This one binds the page to
``--bind``; its ZeroMQ socket (the viewer node's link to it) is always on loopback.
It exits when its parent (the viewer node) is gone, even if that was SIGKILLed.

``python -m services.viewer.server --bind 127.0.0.1`` prints
``zmq_url=...`` and ``web_url=...`` lines, then serves.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
from collections.abc import Sequence
from typing import IO, Any

from bus.errors import HricellError

__all__ = ["start_server", "url_host"]

_WILDCARDS = ("0.0.0.0", "::")


def url_host(bind: str) -> str:
    """The host a URL of a server bound to ``bind`` names (loopback for a wildcard)."""
    if bind in _WILDCARDS:
        return "127.0.0.1"
    return f"[{bind}]" if ":" in bind else bind


def start_server(bind: str) -> tuple[subprocess.Popen[bytes], str, str]:
    """Start the server as a child process.

    Returns:
        (the process, its ZeroMQ URL, the page's URL).

    Raises:
        HricellError: The server exited before it was ready (e.g. the address cannot be
            bound).
    """
    proc = subprocess.Popen(
        [sys.executable, "-u", "-m", "services.viewer.server", "--bind", bind],
        stdout=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
    )
    assert proc.stdout is not None
    urls: dict[str, str] = {}
    while len(urls) < 2:
        line = proc.stdout.readline().decode("utf-8", "replace").strip()
        if not line and proc.poll() is not None:
            raise HricellError(
                f"the viewer's web server (bind {bind!r}) exited with code {proc.returncode} "
                "before it was ready"
            )
        name, sep, value = line.partition("=")
        if sep and name in ("zmq_url", "web_url"):
            urls[name] = value
    # Keep reading what it prints (so it never blocks on a full pipe) until it exits.
    threading.Thread(target=_drain, args=(proc.stdout,), daemon=True).start()
    return proc, urls["zmq_url"], urls["web_url"]


def _drain(pipe: IO[bytes]) -> None:
    with pipe:
        for _ in pipe:
            pass


def _bridge(bind: str) -> Any:
    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class BoundBridge(ZMQWebSocketBridge):  # type: ignore[misc]
        """meshcat's bridge with the page listening on ``bind`` only."""

        def make_app(self) -> Any:
            app = super().make_app()
            listen = app.listen

            def bound_listen(port: int, address: str = "", **kw: Any) -> Any:
                return listen(port, address=address or bind, **kw)

            app.listen = bound_listen
            return app

    # The ZeroMQ socket binds the bridge's host: keep that on loopback.
    bridge = BoundBridge(host="127.0.0.1")
    bridge.web_url = f"http://{url_host(bind)}:{bridge.fileserver_port}/static/"
    return bridge


def main(argv: Sequence[str] | None = None) -> int:
    """Serve until the parent process is gone."""
    parser = argparse.ArgumentParser(prog="python -m services.viewer.server")
    parser.add_argument("--bind", default="127.0.0.1", help="address the page listens on")
    args = parser.parse_args(argv)
    parent = os.getppid()
    bridge = _bridge(args.bind)

    import tornado.ioloop

    def check_parent() -> None:
        if os.getppid() != parent:  # re-parented: the viewer node is gone
            bridge.ioloop.stop()

    tornado.ioloop.PeriodicCallback(check_parent, 500).start()
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
