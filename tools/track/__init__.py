"""``hricell track``: the skeleton tracker on recorded depth (a folder, a recording)."""

from tools.track.run import DepthInput, TrackStats, depth_from_folder, depth_from_mcap, track

__all__ = ["DepthInput", "TrackStats", "depth_from_folder", "depth_from_mcap", "track"]
