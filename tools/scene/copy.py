"""Copying a recording with the scene added (``hricell scene``, tools/scene/command.py)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec

from bus import RawSample
from bus.errors import RecordingError
from bus.mcap_reader import RecordingReader
from bus.mcap_writer import McapRecorder
from configs import CONFIGS_DIR
from scene.config import FixedBoxConfig, SceneConfig
from scene.recording import SCENE_SCHEMAS, scene_schemas
from sensors.camera import CameraMount
from services.cellconfig import load_cell_config

__all__ = ["SceneStats", "add_scene"]
DEFAULT_ROBOT = CONFIGS_DIR / "robots" / "lrmate200ib_opw.toml"


@dataclass
class SceneStats:
    """What ``add_scene`` did: messages copied, scene messages added per stream,
    recorded messages that did not decode (counted, copied, not drawn)."""

    copied: int = 0
    added: dict[str, int] | None = None
    undecodable: int = 0


def _mounts(settings: Any) -> Iterator[CameraMount]:
    """Every camera mount in a service's settings (``camera``, ``cameras``...)."""
    if settings is None:
        return
    for name in getattr(settings, "__struct_fields__", ()):
        v = getattr(settings, name)
        for item in v if isinstance(v, tuple | list) else (v,):
            if isinstance(item, CameraMount):
                yield item


def _cell_scene(config: Path | None) -> SceneConfig:
    """The scene a cell config describes: a service's own ``scene`` table (the
    recorder's) if one has it, else the first robot, every camera mount and the AR
    session's fixed boxes its services name."""
    if config is None:
        return SceneConfig(robot=str(DEFAULT_ROBOT))
    cell = load_cell_config(config)
    base = Path(config).parent
    robot, mounts, boxes = None, [], []
    for svc in cell.services.values():
        s = svc.settings
        own = getattr(s, "scene", None)
        if isinstance(own, SceneConfig):
            return msgspec.structs.replace(own, robot=str(base / own.robot))
        mounts += list(_mounts(s))
        if robot is None and isinstance(getattr(s, "robot", None), str) and s.robot:
            robot = str(base / s.robot)
        for fixed in getattr(getattr(s, "session", None), "fixed", ()):
            boxes.append(
                FixedBoxConfig(
                    name=fixed.name, center_m=tuple(fixed.center_m), size_m=tuple(fixed.size_m)
                )
            )
    return SceneConfig(robot=robot or str(DEFAULT_ROBOT), cameras=tuple(mounts), boxes=tuple(boxes))


def add_scene(src: Path, dst: Path, config: Path | None = None) -> SceneStats:
    """Copy the recording ``src`` to ``dst`` with the scene channels added (a scene
    ``src`` already has is made again, not copied).

    Raises:
        RecordingError: ``src`` cannot be read, ``dst`` is ``src``, or cannot be written.
        ConfigError: The cell config is bad.
    """
    if dst.resolve() == src.resolve():
        raise RecordingError(str(dst), "is the recording itself: write the copy elsewhere")
    scene = _cell_scene(config).samples(Path)
    reader = RecordingReader(src)
    meta = reader.summarize().metadata.get("hricell", {})
    out = McapRecorder(dst, metadata=meta or None)
    for name, data in scene_schemas().items():
        out.add_protobuf_schema(name, data)
    stats = SceneStats()
    try:
        for m in reader.messages():
            if m.key.split("/", 2)[-1] in SCENE_SCHEMAS:
                continue  # an earlier scene: made again below
            sample = RawSample(m.key, m.data, m.encoding, m.log_time_ns)
            out.write(sample)
            stats.copied += 1
            for s in scene.after(sample):
                out.write(s)
    finally:
        out.close()
    stats.added, stats.undecodable = dict(scene.added), scene.undecodable
    return stats
