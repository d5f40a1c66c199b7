"""Structured logging: one JSON object per line on stderr."""

from __future__ import annotations

import json
import logging
import sys
import time
from typing import Any

__all__ = ["JsonFormatter", "setup_logging"]

_STANDARD = set(vars(logging.makeLogRecord({})).keys()) | {"message", "asctime"}


class JsonFormatter(logging.Formatter):
    """Formats records as ``{"t": ..., "level": ..., "service": ..., "msg": ..., ...}``.

    Extra fields passed with ``extra={...}`` are included as they are.

    Args:
        service: Instance name put on every line.
        host: Host name put on every line.
    """

    def __init__(self, service: str, host: str) -> None:
        super().__init__()
        self._service = service
        self._host = host

    def format(self, record: logging.LogRecord) -> str:
        line: dict[str, Any] = {
            "t": round(record.created, 6),
            "level": record.levelname.lower(),
            "service": self._service,
            "host": self._host,
            "logger": record.name,
            "msg": record.getMessage(),
        }
        for k, v in vars(record).items():
            if k not in _STANDARD and not k.startswith("_"):
                line[k] = v
        if record.exc_info:
            line["exc"] = self.formatException(record.exc_info)
        return json.dumps(line, default=str)


def setup_logging(service: str, host: str, level: str = "INFO") -> logging.Logger:
    """Send the root logger's records to stderr as JSON lines; return the service's logger."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter(service, host))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)
    logging.Formatter.converter = time.gmtime
    return logging.getLogger(f"hricell.{service}")
