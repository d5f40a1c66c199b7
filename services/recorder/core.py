"""Recorder settings; the writing itself is :class:`bus.mcap_writer.McapRecorder`."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import msgspec

from bus.errors import RecordingError
from bus.mcap_writer import COMPRESSIONS
from scene.config import SceneConfig

__all__ = ["RecorderSettings", "free_path"]


class RecorderSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<recorder>]``.

    Attributes:
        out: Output file (relative to the config file's folder).
        keys: Key expressions to record; empty means all of the cell.
        flush_period_s: Longest time between two chunk flushes.
        queue_depth: Samples buffered per key before the oldest is dropped.
        compression: Chunk compression.
        overwrite: Replace an existing file. Off by default: a restarted
            recorder writes ``NAME.1.mcap`` (and so on) beside the old file,
            so a crash never loses the recording made before it.
        scene: Also record the 3D scene (``scene.config.SceneConfig``); ``None``: not.
    """

    out: str
    keys: tuple[str, ...] = ()
    flush_period_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.5
    queue_depth: Annotated[int, msgspec.Meta(ge=1)] = 512
    compression: str = "zstd"
    overwrite: bool = False
    scene: SceneConfig | None = None

    def __post_init__(self) -> None:
        if self.compression not in COMPRESSIONS:
            raise ValueError(
                f"compression = {self.compression!r}; allowed: {', '.join(COMPRESSIONS)}"
            )


def free_path(path: Path, overwrite: bool) -> Path:
    """``path``, or ``stem.N.suffix`` with the smallest free N if it exists and must be
    kept. The path returned is created (empty) here, atomically: two recorders
    starting at once never get the same one."""
    if overwrite:
        return path
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RecordingError(str(path), f"cannot create: {exc.strerror}") from None
    n = 0
    while True:
        candidate = path if n == 0 else path.with_name(f"{path.stem}.{n}{path.suffix}")
        try:
            os.close(os.open(candidate, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
        except FileExistsError:
            n += 1
            continue
        except OSError as exc:
            raise RecordingError(str(candidate), f"cannot create: {exc.strerror}") from None
        return candidate
