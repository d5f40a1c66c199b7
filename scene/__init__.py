"""The cell as a Foxglove 3D scene: transforms and scene entities from hricell's
messages (``scene.core``), for recordings (the recorder, ``hricell scene``) and live
viewers (the ``foxglove`` service).

Names load lazily (PEP 562), so a config naming a scene (``scene.config``) loads without
importing the kinematics or Foxglove's classes.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from scene.cameras import camera_frames
    from scene.config import FixedBoxConfig, SceneConfig
    from scene.core import FixedBox, SceneCore, SceneOut, SceneSettings
    from scene.layout import cell_layout
    from scene.recording import SCENE_SCHEMAS, SceneSamples, scene_schemas

_WHERE = {
    "camera_frames": "scene.cameras",
    "FixedBoxConfig": "scene.config",
    "SceneConfig": "scene.config",
    "FixedBox": "scene.core",
    "SceneCore": "scene.core",
    "SceneOut": "scene.core",
    "SceneSettings": "scene.core",
    "SCENE_SCHEMAS": "scene.recording",
    "SceneSamples": "scene.recording",
    "scene_schemas": "scene.recording",
    "cell_layout": "scene.layout",
}

__all__ = [
    "SCENE_SCHEMAS",
    "FixedBox",
    "FixedBoxConfig",
    "SceneConfig",
    "SceneCore",
    "SceneOut",
    "SceneSamples",
    "SceneSettings",
    "camera_frames",
    "cell_layout",
    "scene_schemas",
]


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'scene' has no attribute {name!r}")
