"""``hricell scene``: a recording with the cell's 3D scene added (docs/recording-format.md)."""

from tools.scene.copy import SceneStats, add_scene

__all__ = ["SceneStats", "add_scene"]
