"""The ``realsense`` camera source playing a RealSense ``.bag`` recording (when a sample exists)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest


def test_realsense_source_plays_a_bag_file(shared_data: Path) -> None:
    bags = sorted(shared_data.rglob("*.bag"))
    if not bags:
        pytest.skip(
            f"no RealSense .bag sample under {shared_data} (searched **/*.bag): "
            "the realsense source's file playback is untested"
        )
    try:
        import pyrealsense2  # noqa: F401
    except ImportError as exc:
        pytest.skip(f"pyrealsense2 does not load here: {exc}")
    from services.camera.devices import realsense_frames

    frames = realsense_frames("", str(bags[0]), 0, 0, 0, loop=False)
    stamp, depth_mm, k_depth, _, _ = next(frames)
    frames.close()
    assert stamp > 0 and depth_mm is not None and k_depth is not None
    assert depth_mm.shape == (k_depth.height, k_depth.width) and depth_mm.dtype == np.uint16
    assert (depth_mm > 0).mean() > 0.1  # a real depth frame, mostly valid
