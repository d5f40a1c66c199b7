"""The live Foxglove service: the cell's streams and 3D scene on Foxglove's WebSocket
protocol (docs/recording-format.md, "Live in Foxglove")."""

from services.foxglove.settings import DEFAULT_STREAMS, FoxgloveSettings

__all__ = ["DEFAULT_STREAMS", "FoxgloveSettings"]
