"""``hricell scene RECORDING --out FILE [--config CELL]``: a copy of a recording with the
cell's 3D scene added as Foxglove channels (``scene/transforms``, ``scene/entities``,
``scene/truth``; ``scene.core``), for recordings made before the scene was recorded.

The cell config gives the robot and the cameras' mounts: ``--config``, else the
``cell.toml`` beside the recording (``hricell demo`` leaves one), else the recording's
robot alone (no camera frames). Every recorded message is copied untouched; the scene's
messages get the log time of the message they came from.
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = [
    "add_layout_parser",
    "add_parser",
    "add_picture_parser",
    "run",
    "run_layout",
    "run_picture",
]


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``scene`` to the CLI."""
    p = sub.add_parser(
        "scene", help="copy a recording with the cell's 3D scene added (Foxglove channels)"
    )
    p.add_argument("recording", type=Path)
    p.add_argument("--out", type=Path, required=True, help="the copy (not the recording)")
    p.add_argument(
        "--config", type=Path, help="the cell config (default: cell.toml beside the recording)"
    )


def add_layout_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``layout`` to the CLI."""
    p = sub.add_parser(
        "layout", help="write a Foxglove layout for a cell: its 3D scene, an overlay, plots"
    )
    p.add_argument("--cell", required=True, help="the cell id (its keys are the topics)")
    p.add_argument("--camera", action="append", default=[], help="a camera's AR overlay")
    p.add_argument(
        "--depth-camera",
        action="append",
        default=[],
        help="a camera whose point cloud the 3D panel shows",
    )
    p.add_argument("--out", type=Path, required=True, help="the layout file (JSON)")


def add_picture_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``scene-picture`` to the CLI."""
    p = sub.add_parser(
        "scene-picture",
        help="draw a recording's 3D scene at one moment, from its scene channels alone (PNG)",
    )
    p.add_argument("recording", type=Path)
    p.add_argument("--out", type=Path, required=True, help="the picture (PNG)")
    p.add_argument(
        "--at",
        type=float,
        help="seconds from the recording's start (default: when the S_p envelope was reddest)",
    )


def run_picture(args: argparse.Namespace) -> int:
    """Run ``hricell scene-picture``; 0 done, 2 no scene or unreadable (main prints it)."""
    from tools.scene.picture import scene_picture

    st = scene_picture(args.recording, args.out, args.at)
    print(
        f"{args.out}: the scene at {st.at_s} s: {st.entities} entities ({st.primitives} "
        f"primitives), {st.points} points"
        + (f"; {st.unplaced} not drawn (their frame does not reach base)" if st.unplaced else "")
    )
    return 0


def run_layout(args: argparse.Namespace) -> int:
    """Run ``hricell layout``."""
    from scene import cell_layout

    args.out.write_text(cell_layout(args.cell, args.camera, args.depth_camera))
    print(f"{args.out}: Foxglove -> Layout -> Import from file")
    return 0


def run(args: argparse.Namespace) -> int:
    """Run ``hricell scene``; 0 done, 2 unreadable input (main prints the error)."""
    config = args.config
    if config is None and (args.recording.parent / "cell.toml").is_file():
        config = args.recording.parent / "cell.toml"
    from tools.scene.copy import add_scene

    stats = add_scene(args.recording, args.out, config)
    added = ", ".join(f"{k} {v}" for k, v in (stats.added or {}).items())
    print(f"{args.out}: {stats.copied} messages copied, scene added: {added}")
    if stats.undecodable:
        print(f"  {stats.undecodable} recorded messages did not decode (copied, not drawn)")
    return 0
