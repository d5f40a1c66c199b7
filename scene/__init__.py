"""The cell as a Foxglove 3D scene: transforms and scene entities from hricell's
messages (``scene.core``), for recordings (``hricell scene``) and live viewers."""

from scene.cameras import camera_frames
from scene.core import FixedBox, SceneCore, SceneOut, SceneSettings
from scene.recording import SCENE_SCHEMAS, SceneSamples, scene_schemas

__all__ = [
    "SCENE_SCHEMAS",
    "FixedBox",
    "SceneCore",
    "SceneOut",
    "SceneSamples",
    "SceneSettings",
    "camera_frames",
    "scene_schemas",
]
