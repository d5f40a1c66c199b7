"""Versioned calibration files (``hricell calibrate`` writes them, services load them)."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from bus.errors import CalibrationError

__all__ = ["SCHEMA", "read_calibration", "write_calibration"]

SCHEMA = "hricell.calibration/1"


def write_calibration(
    path: Path, kind: str, result: dict[str, Any], source: dict[str, Any]
) -> None:
    """Write ``{"schema", "kind", "created_ns", "source", "result"}`` as JSON."""
    doc = {
        "schema": SCHEMA,
        "kind": kind,
        "created_ns": time.time_ns(),
        "source": source,
        "result": result,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2) + "\n")


def read_calibration(path: Path, kind: str) -> dict[str, Any]:
    """The ``result`` of a calibration file of ``kind``.

    Raises:
        CalibrationError: Missing file, not JSON, wrong schema or kind (``file: problem``).
    """
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such calibration file") from None
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"{path}: not JSON ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: cannot read: {exc}") from None
    if not isinstance(doc, dict):
        raise CalibrationError(f"{path}: a {type(doc).__name__}, expected a JSON object")
    if doc.get("schema") != SCHEMA:
        raise CalibrationError(f"{path}:schema: {doc.get('schema')!r}, expected {SCHEMA!r}")
    if doc.get("kind") != kind:
        raise CalibrationError(f"{path}:kind: {doc.get('kind')!r}, expected {kind!r}")
    result = doc.get("result")
    if not isinstance(result, dict):
        raise CalibrationError(f"{path}:result: {result!r}, expected an object of results")
    return result
