"""``hricell track --depth DIR | --mcap FILE --camera NAME | --live NAME --out
FILE.mcap|.csv``: the skeleton tracker on recorded depth or a window of a running
cell's camera, with a per-frame summary and the gestures found."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from tools.standalone import add_bus_args

if TYPE_CHECKING:
    from tools.track.run import DepthInput

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``track`` to the CLI."""
    p = sub.add_parser(
        "track", help="track people (skeletons, gestures) in recorded or live depth frames"
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--depth", type=Path, help="a folder of 16-bit depth PNGs (name order)")
    src.add_argument("--mcap", type=Path, help="a recording with camera/NAME/depth")
    src.add_argument(
        "--live",
        metavar="NAME",
        help="a running cell's camera/NAME/depth (with --config or --connect, --seconds)",
    )
    p.add_argument("--camera", help="with --mcap: the camera's name")
    p.add_argument(
        "--depth-scale",
        type=float,
        default=1.0,
        help="with --depth: millimetres per image unit (1 for 16UC1 mm; URFD: 0.091554)",
    )
    p.add_argument("--fps", type=float, default=30.0, help="with --depth: frames per second")
    p.add_argument(
        "--intrinsics",
        type=Path,
        help="with --depth: an intrinsics file (hricell calibrate intrinsics --out); "
        "default: the nominal Kinect v1 depth camera (fx = fy = 580 px, 640x480)",
    )
    p.add_argument(
        "--pose",
        type=Path,
        help="a camera-robot or handeye file (base_T_camera); default: the floor's frame",
    )
    p.add_argument(
        "--learn-background",
        action="store_true",
        help="learn the background as the cell does, not from the frames' median",
    )
    p.add_argument(
        "--seconds", type=float, default=10.0, help="with --live: how long to take frames"
    )
    add_bus_args(
        p,
        cell_default=None,
        cell_help="the cell id of the written keys (default: track); with --live and no "
        "--config, the running cell's id (default: cell1)",
    )
    p.add_argument("--out", type=Path, required=True, help="FILE.mcap or FILE.csv")
    p.add_argument("--quiet", action="store_true", help="no per-frame lines")


def run(args: argparse.Namespace) -> int:
    """Run ``hricell track``; 0 done, 2 bad input (main prints it)."""
    import numpy as np

    from bus.calibration_file import read_calibration
    from bus.errors import CalibrationError, HricellError
    from sensors import KINECT_V1_DEPTH
    from tools.bench.real_depth_evaluate import floor_frame
    from tools.calibrate.inputs import load_intrinsics
    from tools.track.run import depth_from_folder, depth_from_mcap, median_background, track

    cell = args.cell or "track"
    if args.live:
        depth, cell = _live(args)
    elif args.mcap:
        if not args.camera:
            raise HricellError("--mcap needs --camera NAME (whose depth to track)")
        depth = depth_from_mcap(args.mcap, args.camera)
    else:
        k = load_intrinsics(args.intrinsics)
        if k is None:
            print("no --intrinsics: the nominal Kinect v1 depth camera (fx = fy = 580 px)")
            k = KINECT_V1_DEPTH
        depth = depth_from_folder(args.depth, k, args.depth_scale, args.fps)
    # One median serves the floor and the background (neither needs it with a pose
    # and a learnt background).
    bg = None if args.pose and args.learn_background else median_background(depth.frames)
    if args.pose:
        for kind in ("camera-robot", "handeye"):
            try:
                r = read_calibration(args.pose, kind)
                break
            except CalibrationError:
                continue
        else:
            raise CalibrationError(f"{args.pose}: not a camera-robot or handeye file")
        base_T_depth = np.asarray(r.get("base_T_camera"), dtype=float)
        if base_T_depth.shape != (4, 4):
            raise CalibrationError(f"{args.pose}:result.base_T_camera: not a 4x4 matrix")
    else:
        assert bg is not None  # computed whenever there is no pose
        base_T_depth = floor_frame(bg, depth.k)
        print(f"the floor's frame: the camera {base_T_depth[2, 3]:.2f} m above it")
    stats = track(
        depth, base_T_depth, args.out, cell, background_m=None if args.learn_background else bg
    )
    if not args.quiet:
        print("\n".join(stats.lines))
    if depth.left_out:
        said = ", ".join(f"{n} {why}" for why, n in depth.left_out.items())
        print(f"frames left out: {said}")
    print(
        f"{args.out}: {stats.frames} frames, people in {stats.with_people}, "
        f"{len(stats.tracks)} tracks, {len(stats.gestures)} gestures"
    )
    for g in stats.gestures:
        print(f"  {g.gesture} {g.hand} by track {g.track_id} at {g.stamp_ns / 1e9:.2f} s")
    return 0


def _live(args: argparse.Namespace) -> tuple[DepthInput, str]:
    """``--seconds`` of the running cell's camera ``--live``, and the cell's id."""
    from bus import ZenohBus
    from tools.standalone import bus_from_args
    from tools.track.run import depth_from_bus

    args.cell = args.cell or "cell1"
    bus_config, cell_id, _host = bus_from_args(args)
    bus = ZenohBus(bus_config, cell_id)
    try:
        print(f"taking {args.seconds:g} s of camera/{args.live}/depth from cell {cell_id!r}")
        return depth_from_bus(bus, args.live, args.seconds), cell_id
    finally:
        bus.close()
