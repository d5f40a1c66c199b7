"""The 3D cell viewer (meshcat in a browser), fed from the bus."""

from services.viewer.core import SceneOp, ViewerCore, ViewerSettings

__all__ = ["SceneOp", "ViewerCore", "ViewerSettings"]
