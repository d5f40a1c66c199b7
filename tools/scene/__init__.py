"""``hricell scene``: a recording with the cell's 3D scene added (docs/recording-format.md)."""

from tools.scene.copy import SCENE_SCHEMAS, SceneStats, add_scene

__all__ = ["SCENE_SCHEMAS", "SceneStats", "add_scene"]
