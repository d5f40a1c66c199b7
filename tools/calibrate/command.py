"""``hricell calibrate ...``: offline calibration procedures that write calibration files."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from bus.calibration_file import read_calibration, write_calibration
from bus.errors import CalibrationError
from configs import CONFIGS_DIR, resolve
from sensors.calibration.board import BoardSpec, detect
from sensors.calibration.handeye import METHODS as HANDEYE_METHODS
from sensors.calibration.handeye import handeye, load_pose_pairs
from sensors.calibration.intrinsics import calibrate_intrinsics
from sensors.calibration.rigid import affine_fit, ransac_rigid_fit
from services.calibration.procedures import (
    CameraRobotProcedure,
    HandEyeProcedure,
    RegistrationProcedure,
    Solution,
)
from tools.calibrate.inputs import (
    images_from_folder,
    images_from_mcap,
    load_arm,
    load_intrinsics,
    read_points,
)
from tools.calibrate.offline import solve_recording
from tools.calibrate.online import run_online
from tools.standalone import add_bus_args

__all__ = ["add_parser", "run"]

BOARD_HELP = "squares_x=7,squares_y=5,square_m=0.030,marker_m=0.022,dict=DICT_4X4_50"
#: The simulator's robot.
DEFAULT_ROBOT = CONFIGS_DIR / "robots" / "lrmate200ib_opw.toml"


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
        "disparity",
        help="fit a Kinect v1's raw disparity -> depth constants ([HRI-3D] eq. 8's tan form "
        "and the inverse-linear one) from a plane at known distances",
    )
    src = q.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--pairs", type=Path, help="CSV of raw disparity, distance_m (one measurement a row)"
    )
    src.add_argument(
        "--planes",
        type=Path,
        help="folder of raw disparity images (16-bit PNG) of a plane, each named by its "
        "distance in metres (1.250.png); the trimmed mean of the image's central fifth is used",
    )
    q.add_argument("--json", type=Path, help="write the result here")
    q.add_argument("--out", type=Path, help="write a versioned calibration file here")

    q = procs.add_parser(
        "import",
        help="a calibration made by another tool, as hricell's registration file "
        "(iai_kinect2: intrinsics, rgb_T_depth, depth shift)",
    )
    q.add_argument("source", type=Path, help="iai_kinect2: the sensor's calib_*.yaml folder")
    q.add_argument("--format", required=True, choices=("iai_kinect2",), help="the source's format")
    q.add_argument("--json", type=Path, help="write the result here")
    q.add_argument("--out", type=Path, help="write the registration file here")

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
    q.add_argument(
        "--method",
        default="park",
        choices=list(HANDEYE_METHODS),
        help="OpenCV's AX = XB solver (default: park)",
    )
    q.add_argument("--camera", default="", help="with --mcap: the camera's name in the keys")
    q.add_argument("--board", help=f"with --mcap: {BOARD_HELP}")
    q.add_argument("--robot", type=resolve, default=DEFAULT_ROBOT, help="with --mcap: robot config")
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
    q.add_argument("--robot", type=resolve, default=DEFAULT_ROBOT, help="with --mcap: robot config")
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
    q.add_argument("--robot", type=resolve, default=DEFAULT_ROBOT, help="robot config")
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
    add_bus_args(q)


def _intrinsics(args: argparse.Namespace) -> dict[str, object]:
    spec = BoardSpec.parse(args.board)
    frames = (
        images_from_mcap(args.mcap, args.key, args.every)
        if args.mcap
        else images_from_folder(args.images)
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
        k_rgb=load_intrinsics(args.rgb_intrinsics),
        k_ir=load_intrinsics(args.ir_intrinsics),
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
    ir = dict(images_from_folder(args.ir_images))
    rgb = dict(images_from_folder(args.rgb_images))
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


def _disparity(args: argparse.Namespace) -> dict[str, object]:
    """``calibrate disparity``: both forms' constants fitted, the better one named."""
    import msgspec

    from sensors.disparity_model import fit_disparity_models
    from tools.calibrate.inputs import disparity_pairs_from_csv, disparity_pairs_from_planes

    d, z = (
        disparity_pairs_from_csv(args.pairs)
        if args.pairs
        else disparity_pairs_from_planes(args.planes)
    )
    fits = fit_disparity_models(d, z)
    print(f"{len(d)} measurements, {z.min():.3f} .. {z.max():.3f} m")
    for form, f in fits.items():
        m = f.model
        consts = (
            f"a = {m.a_m:.6f} m, b = {m.b:.3f}, c = {m.c:.6f}"
            if form == "tan"
            else f"c1 = {m.c1:.9f}, c0 = {m.c0:.9f}"
        )
        print(f"  {form:14s} {consts}: RMS {f.rms_m * 1000:.2f} mm, max {f.max_m * 1000:.2f} mm")
    best = min(fits.values(), key=lambda f: f.rms_m)
    other = max(fits.values(), key=lambda f: f.rms_m)
    if other.rms_m - best.rms_m < 0.5e-3:
        print(
            f"both forms explain the data within 0.5 mm RMS; {best.model.form} is "
            f"{(other.rms_m - best.rms_m) * 1000:.2f} mm better"
        )
    else:
        print(f"the {best.model.form} form explains the data better by "
              f"{(other.rms_m - best.rms_m) * 1000:.2f} mm RMS")  # fmt: skip
    keep = ("form", "a_m", "b", "c") if best.model.form == "tan" else ("form", "c1", "c0")
    model = msgspec.to_builtins(best.model)
    fields = ", ".join(f"{k} = {model[k]!r}" for k in keep)
    print(f"freenect camera: source_settings = {{ disparity = {{ {fields} }} }}")
    return {
        "best": best.model.form,
        "measurements": len(d),
        **{
            form: {"model": msgspec.to_builtins(f.model), "rms_m": f.rms_m, "max_m": f.max_m}
            for form, f in fits.items()
        },
    }


def _import(args: argparse.Namespace) -> dict[str, object]:
    """``calibrate import``: another tool's calibration as a registration result."""
    import msgspec

    from sensors.calibration.iai_kinect2 import read_iai_kinect2

    cal = read_iai_kinect2(args.source)
    t_mm = cal.rgb_T_depth[:3, 3] * 1000
    print(
        f"iai_kinect2 {cal.serial}: depth camera at ({t_mm[0]:.1f}, {t_mm[1]:.1f}, "
        f"{t_mm[2]:.1f}) mm in the colour camera frame; depth fx {cal.k_depth.fx:.1f} px, "
        f"colour fx {cal.k_rgb.fx:.1f} px; depth shift {cal.depth_shift_m * 1000:+.1f} mm"
    )
    for note in cal.notes:
        print(f"  {note}")
    # The shape `hricell calibrate registration` writes, and the depth shift, read by
    # every service that takes a registration file.
    args.procedure = "registration"
    return {
        "rgb_T_depth": cal.rgb_T_depth.tolist(),
        "rgb_intrinsics": msgspec.to_builtins(cal.k_rgb),
        "depth_intrinsics": msgspec.to_builtins(cal.k_depth),
        "depth_shift_m": cal.depth_shift_m,
        "imported_from": {"format": args.format, "serial": cal.serial},
    }


def _handeye(args: argparse.Namespace) -> dict[str, object]:
    if args.mcap:
        _need(args, "camera", "board")
        proc = HandEyeProcedure(
            BoardSpec.parse(args.board),
            args.camera,
            load_arm(args.robot),
            mount=args.mount,
            image=args.image,
            k=load_intrinsics(args.intrinsics),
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
            load_arm(args.robot),
            args.marker_radius_m,
            rgb_T_depth=rgb_T_depth,
            threshold_m=args.threshold_m,
            max_joint_speed_rad_s=args.max_joint_speed,
        )
        return _report(solve_recording(proc, args.mcap, args.every))
    cam, base = read_points(args.points)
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
        return run_online(args)
    procedure = {
        "intrinsics": _intrinsics,
        "disparity": _disparity,
        "import": _import,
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
