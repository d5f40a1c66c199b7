"""The cell as a Foxglove 3D scene: transforms and scene entities from hricell's
messages (``scene.core``), for recordings (``hricell scene``) and live viewers."""

from scene.core import FixedBox, SceneCore, SceneOut, SceneSettings

__all__ = ["FixedBox", "SceneCore", "SceneOut", "SceneSettings"]
