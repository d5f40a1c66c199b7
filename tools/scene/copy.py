"""Copying a recording with the scene added (``hricell scene``, tools/scene/command.py)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus import Codec, RawSample
from bus.errors import DecodeError, RecordingError
from bus.keys import stream_of
from bus.mcap_reader import RecordingReader
from bus.mcap_writer import McapRecorder
from configs import CONFIGS_DIR
from kinematics import ArmModel, load_robot_config
from scene import FixedBox, SceneCore, SceneSettings
from scene.cameras import camera_frames
from sensors.camera import CameraMount
from services.cellconfig import load_cell_config

__all__ = ["SCENE_SCHEMAS", "SceneStats", "add_scene"]

#: What a scene stream's samples are.
SCENE_SCHEMAS = {
    "scene/transforms": "foxglove.FrameTransforms",
    "scene/entities": "foxglove.SceneUpdate",
    "scene/truth": "foxglove.SceneUpdate",
}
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


def _cell_scene(config: Path | None) -> tuple[Path, list[CameraMount], list[FixedBox]]:
    """The robot file, the camera mounts and the fixed boxes a cell config names."""
    if config is None:
        return DEFAULT_ROBOT, [], []
    cell = load_cell_config(config)
    robot, mounts, boxes = None, [], []
    for svc in cell.services.values():
        s = svc.settings
        mounts += list(_mounts(s))
        if robot is None and isinstance(getattr(s, "robot", None), str) and s.robot:
            robot = Path(config).parent / s.robot
        for fixed in getattr(getattr(s, "session", None), "fixed", ()):
            boxes.append(FixedBox(fixed.name, tuple(fixed.center_m), tuple(fixed.size_m)))
    return (robot or DEFAULT_ROBOT), mounts, boxes


def add_scene(src: Path, dst: Path, config: Path | None = None) -> SceneStats:
    """Copy the recording ``src`` to ``dst`` with the scene channels added.

    Raises:
        RecordingError: ``src`` cannot be read, ``dst`` is ``src``, or cannot be written.
        ConfigError: The cell config is bad.
    """
    from foxglove.messages import FrameTransforms, SceneUpdate

    if dst.resolve() == src.resolve():
        raise RecordingError(str(dst), "is the recording itself: write the copy elsewhere")
    robot, mounts, boxes = _cell_scene(config)
    core = SceneCore(
        ArmModel.from_config(load_robot_config(robot)),
        camera_frames(mounts),
        SceneSettings(boxes=tuple(boxes)),
    )
    reader = RecordingReader(src)
    meta = reader.summarize().metadata.get("hricell", {})
    out = McapRecorder(dst, metadata=meta or None)
    for cls in (FrameTransforms, SceneUpdate):
        schema = cls.get_schema()
        out.add_protobuf_schema(schema.name, bytes(schema.data))
    codec = Codec()
    stats = SceneStats(added={k: 0 for k in SCENE_SCHEMAS})
    assert stats.added is not None
    try:
        for m in reader.messages():
            out.write(RawSample(m.key, m.data, m.encoding, m.log_time_ns))
            stats.copied += 1
            spec = stream_of(m.key)
            if spec is None:
                continue
            try:
                msg = codec.decode(m.data, spec.msg_type, m.encoding)
            except (DecodeError, ValueError):
                stats.undecodable += 1
                continue
            head, cell, stream = m.key.split("/", 2)  # stream_of took it: hricell/<cell>/...
            prefix = f"{head}/{cell}/"
            for s in core.step(stream, msg):
                enc = f"application/protobuf;{SCENE_SCHEMAS[s.stream]}"
                out.write(RawSample(prefix + s.stream, bytes(s.msg.encode()), enc, m.log_time_ns))
                stats.added[s.stream] += 1
    finally:
        out.close()
    return stats
