"""``hricell calibrate ...``: offline calibration procedures that write calibration files."""

from __future__ import annotations

import argparse
import csv
import json
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.calibration_file import read_calibration, write_calibration
from bus.errors import CalibrationError
from sensors.calibration.board import BoardSpec, detect
from sensors.calibration.handeye import handeye, load_pose_pairs
from sensors.calibration.intrinsics import calibrate_intrinsics
from sensors.calibration.rigid import affine_fit, ransac_rigid_fit
from sensors.pinhole import Intrinsics
from services.calibration.procedures import (
    CameraRobotProcedure,
    HandEyeProcedure,
    RegistrationProcedure,
    Solution,
)
from tools.calibrate.offline import solve_recording

if TYPE_CHECKING:
    from kinematics.model import ArmModel

__all__ = ["add_parser", "run"]

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}
BOARD_HELP = "squares_x=7,squares_y=5,square_m=0.030,marker_m=0.022,dict=DICT_4X4_50"
#: The simulator's robot.
DEFAULT_ROBOT = Path("configs/robots/lrmate200ib_opw.toml")


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``calibrate`` and its procedures to the CLI."""
    p = sub.add_parser("calibrate", help="calibrate cameras and the camera-robot transform")
    procs = p.add_subparsers(dest="procedure", required=True, metavar="PROCEDURE")

    q = procs.add_parser("intrinsics", help="camera intrinsics from ChArUco images")
    src = q.add_mutually_exclusive_group(required=True)
    src.add_argument("--images", type=Path, help="folder of board images")
    src.add_argument("--mcap", type=Path, help="an MCAP recording of a camera's image stream")
    q.add_argument(
        "--key",
        default="",
        help="with --mcap: the image key (default: every RawImage key ending in /rgb or /ir)",
    )
    q.add_argument("--every", type=int, default=15, help="with --mcap: use every Nth frame")
    q.add_argument(
        "--board",
        required=True,
        help=BOARD_HELP,
    )
    q.add_argument("--json", type=Path, help="write the result here")
    q.add_argument("--out", type=Path, help="write a versioned calibration file here")

    q = procs.add_parser(
        "registration", help="RGB <-> depth registration from board views seen by both"
    )
    src = q.add_mutually_exclusive_group(required=True)
    src.add_argument("--mcap", type=Path, help="a recording of camera/NAME/ir and camera/NAME/rgb")
    src.add_argument(
        "--ir-images", type=Path, help="folder of IR images (pairs with --rgb-images by name)"
    )
    q.add_argument("--rgb-images", type=Path, help="with --ir-images: folder of colour images")
    q.add_argument("--camera", default="", help="with --mcap: the camera's name in the keys")
    q.add_argument("--board", required=True, help=BOARD_HELP)
    q.add_argument(
        "--rgb-intrinsics", type=Path, help="intrinsics calibration file of the colour camera"
    )
    q.add_argument(
        "--ir-intrinsics", type=Path, help="intrinsics calibration file of the IR/depth camera"
    )
    q.add_argument("--max-pair-gap-s", type=float, default=0.05, help="IR/RGB frame pairing")
    q.add_argument("--every", type=int, default=1, help="with --mcap: use every Nth frame")
    q.add_argument("--json", type=Path)
    q.add_argument("--out", type=Path)

    q = procs.add_parser("handeye", help="hand-eye (AX = XB) from robot poses and board poses")
    src = q.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--poses",
        type=Path,
        help="folder of pose_NNN.txt (4x4 base->flange) and boardpose_NNN.npz (rvec, tvec)",
    )
    src.add_argument("--mcap", type=Path, help="a recording of camera frames and joint states")
    q.add_argument("--robot-units", default="mm", choices=("mm", "m"), help="with --poses")
    q.add_argument("--method", default="park")
    q.add_argument("--camera", default="", help="with --mcap: the camera's name in the keys")
    q.add_argument("--board", help=f"with --mcap: {BOARD_HELP}")
    q.add_argument("--robot", type=Path, default=DEFAULT_ROBOT, help="with --mcap: robot config")
    q.add_argument(
        "--mount",
        default="board-on-robot",
        choices=("board-on-robot", "camera-on-robot"),
        help="with --mcap: what the robot carries (--poses is camera-on-robot)",
    )
    q.add_argument("--image", default="rgb", choices=("rgb", "ir"), help="with --mcap")
    q.add_argument("--intrinsics", type=Path, help="intrinsics file (else camera_info)")
    q.add_argument("--max-joint-speed", type=float, default=0.05, help="rad/s; still frames only")
    q.add_argument("--every", type=int, default=1, help="with --mcap: use every Nth frame")
    q.add_argument("--json", type=Path)
    q.add_argument("--out", type=Path)

    q = procs.add_parser(
        "camera-robot", help="camera -> robot base from points seen in both frames"
    )
    src = q.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--points",
        type=Path,
        help="CSV: cam_x_m,cam_y_m,cam_z_m,base_x_m,base_y_m,base_z_m",
    )
    src.add_argument("--mcap", type=Path, help="a recording of RGB-D frames and joint states")
    q.add_argument("--threshold-m", type=float, default=0.01, help="RANSAC inlier threshold")
    q.add_argument("--camera", default="", help="with --mcap: the camera's name in the keys")
    q.add_argument("--robot", type=Path, default=DEFAULT_ROBOT, help="with --mcap: robot config")
    q.add_argument("--registration", type=Path, help="with --mcap: registration file (rgb_T_depth)")
    q.add_argument("--marker-radius-m", type=float, default=0.015, help="with --mcap")
    q.add_argument("--max-joint-speed", type=float, default=0.05, help="rad/s; still frames only")
    q.add_argument("--every", type=int, default=1, help="with --mcap: use every Nth frame")
    q.add_argument("--json", type=Path)
    q.add_argument("--out", type=Path)

    q = procs.add_parser(
        "online", help="calibrate from live bus streams; writes the calibration file"
    )
    q.add_argument("what", choices=("registration", "handeye", "camera-robot"))
    q.add_argument("--camera", required=True, help="the camera's name in the keys")
    q.add_argument("--out", type=Path, required=True, help="calibration file to write")
    q.add_argument("--board", default="", help=f"registration, handeye: {BOARD_HELP}")
    q.add_argument("--robot", type=Path, default=DEFAULT_ROBOT, help="robot config")
    q.add_argument("--registration", type=Path, help="camera-robot: registration file")
    q.add_argument("--samples", type=int, default=20, help="views or marker points to collect")
    q.add_argument("--every-s", type=float, default=0.5, help="one image per stream per interval")
    q.add_argument(
        "--mount", default="board-on-robot", choices=("board-on-robot", "camera-on-robot")
    )
    q.add_argument("--image", default="rgb", choices=("rgb", "ir"))
    q.add_argument("--marker-radius-m", type=float, default=0.015)
    q.add_argument("--threshold-m", type=float, default=0.01)
    q.add_argument("--max-joint-speed", type=float, default=0.05, help="rad/s")
    q.add_argument("--timeout", type=float, default=300.0, help="give up after this many seconds")
    q.add_argument("--json", type=Path)
    from tools.cli import _add_bus_args

    _add_bus_args(q)


def _online(args: argparse.Namespace) -> int:
    """Run the calibration node on the zenoh bus until it has written its file."""
    import threading
    import time

    from bus import ZenohBus
    from services.calibration.node import CalibrationNode, CalibrationSettings
    from services.runtime import ServiceContext, install_stop_handlers, setup_logging
    from tools.cli import _bus_from_args

    table = {
        "procedure": args.what,
        "camera": args.camera,
        "out": str(args.out.resolve()),
        "board": args.board,
        "robot": str(args.robot.resolve()),
        "registration": str(args.registration.resolve()) if args.registration else "",
        "samples": args.samples,
        "every_s": args.every_s,
        "mount": args.mount,
        "image": args.image,
        "marker_radius_m": args.marker_radius_m,
        "threshold_m": args.threshold_m,
        "max_joint_speed_rad_s": args.max_joint_speed,
    }
    try:
        settings = msgspec.convert(table, CalibrationSettings)
    except msgspec.ValidationError as exc:
        raise CalibrationError(f"settings: {exc}") from None
    bus_config, cell_id, host = _bus_from_args(args)
    logger = setup_logging("calibration", host)
    ctx = ServiceContext(
        cell_id=cell_id,
        instance="calibration",
        kind="calibration",
        host=host,
        settings=settings,
        logger=logger,
    )
    bus = ZenohBus(bus_config, cell_id, logger=logger)
    stop = threading.Event()
    install_stop_handlers(stop)
    try:
        node = CalibrationNode(ctx, bus)
        runner = threading.Thread(target=node.run, args=(stop,), daemon=True)
        runner.start()
        deadline = time.monotonic() + args.timeout
        shown = ""
        while not (node.core.done or node.failure or stop.is_set()):
            if time.monotonic() > deadline:
                raise CalibrationError(
                    f"timed out after {args.timeout:g} s on the bus: {node.core.progress()}"
                )
            if node.core.progress() != shown:
                shown = node.core.progress()
                print(f"  {shown}", flush=True)
            time.sleep(0.2)
    finally:
        stop.set()
        bus.close()
    if node.failure:
        raise CalibrationError(node.failure)
    if node.core.solution is None:
        return 130  # interrupted
    for line in node.core.solution.report:
        print(line)
    print(f"wrote {node.core.out}")
    if args.json:
        args.json.write_text(json.dumps(node.core.solution.result, indent=2) + "\n")
    return 0


def _images_from_folder(folder: Path) -> Iterator[tuple[str, NDArray[np.uint8] | None]]:
    if not folder.is_dir():
        raise CalibrationError(f"{folder}: not a folder of images")
    files = sorted(f for f in folder.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise CalibrationError(f"{folder}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
    for f in files:
        yield f.name, cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)


def _images_from_mcap(
    path: Path, key: str, every: int
) -> Iterator[tuple[str, NDArray[np.uint8] | None]]:
    """Grey images from a recording's ``foxglove.RawImage`` channels (mono8, rgb8, bgr8)."""
    from bus import Codec
    from bus.mcap_reader import RecordingReader
    from bus.messages import RawImage

    codec = Codec()
    reader = RecordingReader(path, [key] if key else [])
    n = 0
    for m in reader.messages():
        if m.schema != RawImage.SCHEMA or not (key or m.key.endswith(("/rgb", "/ir"))):
            continue
        n += 1
        if (n - 1) % max(every, 1):
            continue
        img = codec.decode(m.data, RawImage, m.encoding)
        name = f"{m.key}@{img.stamp_ns}"
        shape = {
            "mono8": (img.height, img.width),
            "rgb8": (img.height, img.width, 3),
            "bgr8": (img.height, img.width, 3),
        }.get(img.encoding)
        if shape is None:
            yield name, None
            continue
        pixels = np.frombuffer(img.data, np.uint8).reshape(img.height, img.step)[
            :, : int(np.prod(shape[1:]))
        ]
        pixels = pixels.reshape(shape)
        if img.encoding == "rgb8":
            pixels = cv2.cvtColor(pixels, cv2.COLOR_RGB2GRAY)
        elif img.encoding == "bgr8":
            pixels = cv2.cvtColor(pixels, cv2.COLOR_BGR2GRAY)
        yield name, np.ascontiguousarray(pixels)
    if reader.damage:
        print(f"  warning: recording damaged ({reader.damage}); used the frames before it")
    if n == 0:
        raise CalibrationError(f"{path}: no image messages{f' on {key}' if key else ''}")


def _intrinsics(args: argparse.Namespace) -> dict[str, object]:
    spec = BoardSpec.parse(args.board)
    frames = (
        _images_from_mcap(args.mcap, args.key, args.every)
        if args.mcap
        else _images_from_folder(args.images)
    )
    views, rejected = [], {}
    total = 0
    for name, image in frames:
        total += 1
        if image is None:
            rejected[name] = "not a readable image (grey, rgb8 or bgr8)"
            continue
        try:
            views.append(detect(spec, image, name))
        except CalibrationError as exc:
            rejected[name] = exc.problem
    result = calibrate_intrinsics(views, rejected)
    print(
        f"intrinsics from {result.views_used}/{total} views: fx {result.fx:.2f} fy "
        f"{result.fy:.2f} cx {result.cx:.2f} cy {result.cy:.2f} px, RMS {result.rms_px:.3f} px"
    )
    for name, why in result.rejected.items():
        print(f"  rejected {name}: {why}")
    return result.to_json()


def _load_intrinsics(path: Path | None) -> Intrinsics | None:
    """The intrinsics of an ``intrinsics`` calibration file (None without a path)."""
    if path is None:
        return None
    r = read_calibration(path, "intrinsics")
    try:
        w, h = r["image_size"]
        return Intrinsics(
            width=w,
            height=h,
            fx=r["fx"],
            fy=r["fy"],
            cx=r["cx"],
            cy=r["cy"],
            dist=tuple((list(r["dist"]) + [0.0] * 5)[:5]),
        )
    except (KeyError, TypeError, ValueError, msgspec.ValidationError) as exc:
        raise CalibrationError(f"{path}:result: not an intrinsics result ({exc})") from None


def _load_arm(path: Path) -> ArmModel:
    from kinematics import ArmModel, load_robot_config

    if not path.is_file():
        raise CalibrationError(f"{path}: no such robot config (see configs/robots/)")
    return ArmModel.from_config(load_robot_config(path))


def _need(args: argparse.Namespace, *names: str) -> None:
    missing = [f"--{n.replace('_', '-')}" for n in names if not getattr(args, n)]
    if missing:
        raise CalibrationError(f"with --mcap, {' and '.join(missing)} must be given")


def _report(solution: Solution) -> dict[str, object]:
    for line in solution.report:
        print(line)
    return solution.result


def _registration(args: argparse.Namespace) -> dict[str, object]:
    spec = BoardSpec.parse(args.board)
    proc = RegistrationProcedure(
        spec,
        args.camera or "camera",
        k_rgb=_load_intrinsics(args.rgb_intrinsics),
        k_ir=_load_intrinsics(args.ir_intrinsics),
        max_pair_gap_s=args.max_pair_gap_s if args.mcap else 0.0,
    )
    if args.mcap:
        _need(args, "camera")
        return _report(solve_recording(proc, args.mcap, args.every))
    if not args.rgb_images:
        raise CalibrationError("with --ir-images, --rgb-images must be given")
    if not (args.rgb_intrinsics and args.ir_intrinsics):
        raise CalibrationError(
            "image folders carry no intrinsics: give --rgb-intrinsics and --ir-intrinsics "
            "(files from hricell calibrate intrinsics --out)"
        )
    ir = dict(_images_from_folder(args.ir_images))
    rgb = dict(_images_from_folder(args.rgb_images))
    common = sorted(set(ir) & set(rgb))
    if not common:
        raise CalibrationError(
            f"{args.ir_images} and {args.rgb_images}: no image names in common (pairs by name)"
        )
    for i, name in enumerate(common):
        for which, image in (("ir", ir[name]), ("rgb", rgb[name])):
            if image is None:
                raise CalibrationError(f"{name}: not a readable image")
            proc.add_view(which, i, image, name)
    unpaired = len(set(ir) ^ set(rgb))
    if unpaired:
        print(f"  {unpaired} images without a partner of the same name left out")
    return _report(proc.solve())


def _handeye(args: argparse.Namespace) -> dict[str, object]:
    if args.mcap:
        _need(args, "camera", "board")
        proc = HandEyeProcedure(
            BoardSpec.parse(args.board),
            args.camera,
            _load_arm(args.robot),
            mount=args.mount,
            image=args.image,
            k=_load_intrinsics(args.intrinsics),
            max_joint_speed_rad_s=args.max_joint_speed,
        )
        return _report(solve_recording(proc, args.mcap, args.every))
    a, b, names = load_pose_pairs(args.poses, args.robot_units)
    result = handeye(a, b, args.method)
    t = result.flange_T_camera[:3, 3] * 1000
    s = result.spread_std_m * 1000
    print(
        f"hand-eye ({result.method}) from {len(names)} pairs: camera at ({t[0]:.1f}, {t[1]:.1f}, "
        f"{t[2]:.1f}) mm on the flange"
    )
    print(f"board in the base frame: spread (std) x {s[0]:.2f} y {s[1]:.2f} z {s[2]:.2f} mm")
    return result.to_json()


def _read_points(path: Path) -> tuple[np.ndarray, np.ndarray]:
    cols = ("cam_x_m", "cam_y_m", "cam_z_m", "base_x_m", "base_y_m", "base_z_m")
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            missing = [c for c in cols if c not in (reader.fieldnames or [])]
            if missing:
                raise CalibrationError(f"{path}:1: missing columns {', '.join(missing)}")
            rows = []
            for line, row in enumerate(reader, start=2):
                try:
                    rows.append([float(row[c]) for c in cols])
                except (TypeError, ValueError):
                    raise CalibrationError(f"{path}:{line}: a value is not a number") from None
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such file") from None
    a = np.array(rows).reshape(-1, 6)
    return a[:, :3], a[:, 3:]


def _camera_robot(args: argparse.Namespace) -> dict[str, object]:
    if args.mcap:
        _need(args, "camera")
        rgb_T_depth = None
        if args.registration:
            reg = read_calibration(args.registration, "registration")
            rgb_T_depth = np.asarray(reg.get("rgb_T_depth"), dtype=float)
            if rgb_T_depth.shape != (4, 4):
                raise CalibrationError(f"{args.registration}:result.rgb_T_depth: not a 4x4 matrix")
        else:
            print("  no --registration: the depth stream is taken as aligned to the colour one")
        proc = CameraRobotProcedure(
            args.camera,
            _load_arm(args.robot),
            args.marker_radius_m,
            rgb_T_depth=rgb_T_depth,
            threshold_m=args.threshold_m,
            max_joint_speed_rad_s=args.max_joint_speed,
        )
        return _report(solve_recording(proc, args.mcap, args.every))
    cam, base = _read_points(args.points)
    rigid = ransac_rigid_fit(cam, base, threshold_m=args.threshold_m)
    out: dict[str, object] = {
        "base_T_camera": rigid.matrix.tolist(),
        "rigid_rms_m": rigid.rms_m,
        "inliers": int(rigid.inliers.sum()),
        "points": len(cam),
        "rigid_residuals_m": rigid.residuals_m.tolist(),
    }
    print(
        f"rigid (RANSAC): {int(rigid.inliers.sum())}/{len(cam)} inliers, "
        f"RMS {rigid.rms_m * 1000:.2f} mm"
    )
    try:
        aff = affine_fit(cam, base)
        out |= {
            "affine_M": aff.matrix.tolist(),
            "affine_rms_m": float(np.sqrt(np.mean(aff.residuals_m**2))),
            "affine_orthonormality_error": aff.orthonormality_error,
        }
        print(
            "affine ([HRI-3D] eqs. 9-12): "
            f"RMS {np.sqrt(np.mean(aff.residuals_m**2)) * 1000:.2f} mm, "
            f"|M^T M - I| = {aff.orthonormality_error:.4f} (0 for a rotation)"
        )
        if aff.orthonormality_error > 0.01:
            print("  warning: the affine fit is far from a rotation; use the rigid fit")
    except CalibrationError as exc:
        print(f"affine ([HRI-3D] eqs. 9-12): not computed: {exc.problem}")
    return out


def run(args: argparse.Namespace) -> int:
    """Run the chosen procedure; 0 on success, 2 with a clear message on bad input."""
    if args.procedure == "online":
        return _online(args)
    procedure = {
        "intrinsics": _intrinsics,
        "registration": _registration,
        "handeye": _handeye,
        "camera-robot": _camera_robot,
    }
    result = procedure[args.procedure](args)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")
    if args.out:
        source = {k: str(v) for k, v in vars(args).items() if k not in ("json", "out")}
        write_calibration(args.out, args.procedure, result, source)
        print(f"wrote {args.out}")
    return 0
