"""Calibration from recordings: RGB <-> depth registration, hand-eye and camera <-> robot from
simulated sessions written to MCAP (known truth), and the errors bad input gives."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
from numpy.typing import NDArray

from bus import Codec, RawSample
from bus.calibration_file import write_calibration
from bus.codec import encoding_for
from bus.mcap_writer import McapRecorder
from bus.messages import FoxgloveTime, JointState, Message, RawImage
from configs import CONFIGS_DIR
from kinematics import ArmModel, load_robot_config
from kinematics.transforms import invert_transform, make_transform, rpy_to_matrix
from sensors.calibration import BoardSpec, CalibrationError
from sensors.camera_frames import camera_info_message, frame_messages
from sensors.pinhole import Intrinsics
from services.calibration.procedures import CameraRobotProcedure
from tools.calibrate.offline import solve_recording

from ..conftest import REPO_ROOT

BOARD = "squares_x=7,squares_y=5,square_m=0.030,marker_m=0.022,dict=DICT_4X4_50"
BOARD_SIZE_M = (0.21, 0.15)
ROBOT = CONFIGS_DIR / "robots" / "lrmate200ib_opw.toml"


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", *args],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )


def _pose_error(a: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[float, float]:
    """(translation m, rotation deg) between two transforms."""
    dr = a[:3, :3].T @ b[:3, :3]
    angle = np.degrees(np.arccos(np.clip((np.trace(dr) - 1) / 2, -1, 1)))
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), float(angle)


class _Writer:
    """Writes messages of cell ``c`` to an MCAP file."""

    def __init__(self, path: Path) -> None:
        self.rec = McapRecorder(path)
        self.codec = Codec()

    def put(self, stream: str, msg: Message, t_ns: int) -> None:
        self.rec.write(
            RawSample(
                key=f"hricell/c/{stream}",
                payload=self.codec.encode(msg),
                encoding=encoding_for(type(msg)),
                received_ns=t_ns,
            )
        )

    def close(self) -> None:
        self.rec.close()


def _mono(stamp_ns: int, frame_id: str, grey: NDArray[np.uint8]) -> RawImage:
    h, w = grey.shape
    return RawImage(
        stamp_ns=stamp_ns,
        timestamp=FoxgloveTime.from_ns(stamp_ns),
        frame_id=frame_id,
        width=w,
        height=h,
        encoding="mono8",
        step=w,
        data=np.ascontiguousarray(grey).tobytes(),
    )


@pytest.fixture(scope="module")
def board_image() -> NDArray[np.uint8]:
    img: NDArray[np.uint8] = (
        BoardSpec.parse(BOARD).board().generateImage((7 * 120, 5 * 120), marginSize=0)
    )
    return img


# --- RGB <-> depth registration -----------------------------------------------------------


def _record_board_pairs(
    path: Path,
    board_image: NDArray[np.uint8],
    n: int = 10,
    ir_size: tuple[int, int] | None = None,
) -> NDArray[np.float64]:
    """IR (mono8) and RGB views of a board from a Kinect v1 with [HRI-3D]'s registration."""
    from sensors.kinect import KINECT_V1_DEPTH, KINECT_V1_RGB, kinect_rgb_T_depth
    from sim.board_views import BoardViewRenderer, random_board_poses

    rgb_T_depth = kinect_rgb_T_depth().matrix()
    r_rgb, r_ir = BoardViewRenderer(KINECT_V1_RGB), BoardViewRenderer(KINECT_V1_DEPTH)
    w = _Writer(path)
    poses = random_board_poses(np.random.default_rng(8), n, BOARD_SIZE_M, (0.5, 0.9))
    for i, depth_T_board in enumerate(poses):
        stamp = 1_000_000_000 + i * 500_000_000
        ir = r_ir.render(depth_T_board, board_image, BOARD_SIZE_M)
        if ir_size is not None:
            ir = np.zeros((ir_size[1], ir_size[0]), dtype=np.uint8) + 90
        grey = r_rgb.render(rgb_T_depth @ depth_T_board, board_image, BOARD_SIZE_M)
        rgb = np.repeat(grey[..., None], 3, axis=2)
        for stream, msg in frame_messages("k", stamp + 3_000_000, None, None, rgb, KINECT_V1_RGB):
            w.put(stream, msg, stamp)
        w.put("camera/k/ir", _mono(stamp, "k_depth", ir), stamp)
        w.put("camera/k/camera_info", camera_info_message(KINECT_V1_DEPTH, stamp, "k_depth"), stamp)
    w.close()
    return rgb_T_depth


def test_registration_from_a_recording(board_image: NDArray[np.uint8], tmp_path: Path) -> None:
    truth = _record_board_pairs(tmp_path / "reg.mcap", board_image)
    out, cal = tmp_path / "reg.json", tmp_path / "cal" / "registration.json"
    r = _cli(
        "calibrate",
        "registration",
        "--mcap",
        str(tmp_path / "reg.mcap"),
        "--camera",
        "k",
        "--board",
        BOARD,
        "--json",
        str(out),
        "--out",
        str(cal),
    )
    assert r.returncode == 0, r.stderr
    assert "mean pixel gap at the board corners: before" in r.stdout
    res = json.loads(out.read_text())
    dt, dr = _pose_error(np.array(res["rgb_T_depth"]), truth)
    assert dt < 0.002 and dr < 0.2, (dt, dr)
    assert res["views_used"] == 10
    assert res["mean_gap_after_px"] < 0.5 < 5.0 < res["mean_gap_before_px"], res
    doc = json.loads(cal.read_text())
    assert doc["schema"] == "hricell.calibration/1" and doc["kind"] == "registration"


def test_registration_from_image_folders(board_image: NDArray[np.uint8], tmp_path: Path) -> None:
    import cv2

    from sensors.kinect import KINECT_V1_DEPTH, KINECT_V1_RGB
    from sim.board_views import BoardViewRenderer, random_board_poses

    rgb_T_depth = make_transform(rpy_to_matrix(0.01, -0.005, 0.002), np.array([0.025, 0, 0]))
    for d in ("ir", "rgb"):
        (tmp_path / d).mkdir()
    poses = random_board_poses(np.random.default_rng(3), 6, BOARD_SIZE_M, (0.5, 0.9))
    for i, t in enumerate(poses):
        ir = BoardViewRenderer(KINECT_V1_DEPTH).render(t, board_image, BOARD_SIZE_M)
        rgb = BoardViewRenderer(KINECT_V1_RGB).render(rgb_T_depth @ t, board_image, BOARD_SIZE_M)
        cv2.imwrite(str(tmp_path / "ir" / f"v{i}.png"), ir)
        cv2.imwrite(str(tmp_path / "rgb" / f"v{i}.png"), rgb)
    for name, k in (("ir", KINECT_V1_DEPTH), ("rgb", KINECT_V1_RGB)):
        result = {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "dist": list(k.dist)}
        result["image_size"] = [k.width, k.height]
        write_calibration(tmp_path / f"{name}_k.json", "intrinsics", result, {})
    args = ["calibrate", "registration", "--board", BOARD, "--json", str(tmp_path / "r.json")]
    args += ["--ir-images", str(tmp_path / "ir"), "--rgb-images", str(tmp_path / "rgb")]
    r = _cli(*args)
    assert r.returncode == 2 and "--rgb-intrinsics and --ir-intrinsics" in r.stderr
    r = _cli(
        *args,
        "--ir-intrinsics",
        str(tmp_path / "ir_k.json"),
        "--rgb-intrinsics",
        str(tmp_path / "rgb_k.json"),
    )
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "r.json").read_text())
    dt, dr = _pose_error(np.array(res["rgb_T_depth"]), rgb_T_depth)
    assert dt < 0.002 and dr < 0.2, (dt, dr)


# --- hand-eye: a board on the flange, a static camera -------------------------------------


def _joints(t: int, names: tuple[str, ...], q: NDArray[np.float64]) -> JointState:
    return JointState(stamp_ns=t, names=names, position_rad=tuple(q.tolist()))


def _record_board_on_robot(
    path: Path, board_image: NDArray[np.uint8], poses: int = 20
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Joint states and RGB views of a board on the flange; returns (base_T_camera,
    flange_T_board). The robot holds each pose 0.4 s; one frame per pose mid-hold, one while
    moving (which the procedure must leave out)."""
    from sim.board_views import BoardViewRenderer

    arm = ArmModel.from_config(load_robot_config(ROBOT))
    names = tuple(j.name for j in arm.config.joints)
    k = Intrinsics(width=640, height=480, fx=600.0, fy=600.0, cx=320.0, cy=240.0)
    renderer = BoardViewRenderer(k)
    q0 = np.array([0.0, 0.2, -0.1, 0.0, -1.2, 0.0])
    # The board 6 cm beyond the flange, its picture facing out along the flange's z (the
    # board's own z points back at the flange); the camera 0.6 m in front of it.
    half = np.array([BOARD_SIZE_M[0] / 2, BOARD_SIZE_M[1] / 2, 0.0])
    flange_T_board = make_transform(rpy_to_matrix(np.pi, 0.0, 0.3), np.zeros(3))
    flange_T_board[:3, 3] = np.array([0.0, 0.0, 0.06]) - flange_T_board[:3, :3] @ half
    camera_T_board0 = np.eye(4)
    camera_T_board0[:3, 3] = np.array([0.0, 0.0, 0.6]) - camera_T_board0[:3, :3] @ half
    base_T_camera = arm.fk(q0, "flange") @ flange_T_board @ invert_transform(camera_T_board0)
    rng = np.random.default_rng(1)
    w = _Writer(path)
    t = 0
    for _ in range(poses):
        q = q0 + np.concatenate([rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.45, 0.45, 3)])
        moving = q + 0.05
        for j in range(50):  # 125 Hz: 0.4 s still, then 0.2 s on the way to the next pose
            w.put("robot/joint_state", _joints(t, names, q), t)
            if j == 25:
                cam_T_board = invert_transform(base_T_camera) @ arm.fk(q, "flange") @ flange_T_board
                grey = renderer.render(cam_T_board, board_image, BOARD_SIZE_M)
                rgb = np.repeat(grey[..., None], 3, axis=2)
                for stream, msg in frame_messages("cam", t, None, None, rgb, k):
                    w.put(stream, msg, t)
            t += 8_000_000
        for j in range(25):
            qj = q + (moving - q) * j / 25
            w.put("robot/joint_state", _joints(t, names, qj), t)
            if j == 12:  # a frame while moving: the board pose there is not used
                for stream, msg in frame_messages("cam", t, None, None, rgb, k):
                    w.put(stream, msg, t)
            t += 8_000_000
    w.close()
    return base_T_camera, flange_T_board


def test_handeye_board_on_robot_from_a_recording(
    board_image: NDArray[np.uint8], tmp_path: Path
) -> None:
    base_T_camera, flange_T_board = _record_board_on_robot(tmp_path / "he.mcap", board_image)
    out = tmp_path / "he.json"
    r = _cli(
        "calibrate",
        "handeye",
        "--mcap",
        str(tmp_path / "he.mcap"),
        "--camera",
        "cam",
        "--board",
        BOARD,
        "--robot",
        str(ROBOT),
        "--json",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    assert "robot moving" in r.stdout  # the frames taken while moving were left out
    res = json.loads(out.read_text())
    assert res["pairs"] == 20 and res["mount"] == "board-on-robot"
    dt, dr = _pose_error(np.array(res["base_T_camera"]), base_T_camera)
    assert dt < 0.002 and dr < 0.1, (dt, dr)
    dt, _ = _pose_error(np.array(res["flange_T_board"]), flange_T_board)
    assert dt < 0.002 and max(res["board_spread_std_m"]) < 0.002


# --- camera <-> robot: the tool's markers in a simulated session ------------------------


#: How far the camera-robot fit of :func:`_record_marker_session` may be off: 16 still
#: poses under the depth noise model gave 0.9-3.6 mm (0.04-0.16 deg) over seeds 0-5: a
#: bound at one seed's own error fails on the next change of random numbers.
MARKER_SESSION_DT_M = 0.005


def _record_marker_session(
    path: Path, poses: int = 16, outlier_every: int = 4, seed: int = 3, hold_s: float = 0.85
) -> tuple[NDArray[np.float64], NDArray[np.float64], set[int]]:
    """The simulator's robot moved to ``poses`` still poses, seen by one Kinect with the depth
    noise model; every ``outlier_every``-th colour frame gets a red patch on the wall
    (a wrong detection of marker 1). Returns (base_T_depth, rgb_T_depth, corrupted stamps)."""
    from sim.controller import ControllerSettings, Move
    from sim.depth_effects import DepthEffects
    from sim.engine import CellSim
    from sim.scene import CameraSpec, SimSettings

    cam = CameraSpec(
        name="cam",
        look_from_m=(1.3, 0.9, 1.3),
        look_at_m=(0.45, 0.0, 0.3),
        effects=DepthEffects(noise=True),
        fps=5.0,
    )
    settings = SimSettings(
        seed=seed,
        controller=ControllerSettings(require_override=False),
        cameras=(cam,),
        cycle=False,
    )
    sim = CellSim(settings, CONFIGS_DIR)
    rng = np.random.default_rng(seed)
    w = _Writer(path)
    q = np.asarray(settings.q_home_rad)
    t, step = 0, 10_000_000
    frames = 0
    corrupted: set[int] = set()

    def flush() -> None:
        nonlocal frames
        for o in sim.advance(t):
            msg = o.msg
            if o.stream == "camera/cam/rgb" and isinstance(msg, RawImage):
                frames += 1
                if frames % outlier_every == 0:
                    px = np.frombuffer(msg.data, np.uint8).reshape(480, 640, 3).copy()
                    px[60:100, 40:80] = (255, 0, 0)
                    msg = msgspec.structs.replace(msg, data=px.tobytes())
                    corrupted.add(msg.stamp_ns)
            w.put(o.stream, msg, o.publish_ns)

    for _ in range(poses):
        xyz = rng.uniform([0.3, -0.3, 0.2], [0.6, 0.3, 0.5])
        rot = np.diag([1.0, -1.0, -1.0]) @ rpy_to_matrix(*rng.uniform(-0.4, 0.4, 3))
        q = sim.ik.nearest(make_transform(rot, xyz), q).q
        sim.controller.command(Move(goal_rad=q.copy(), speed_fraction=1.0))
        while not sim.controller.idle:
            t += step
            flush()
        end = t + int(hold_s * 1e9)
        while t < end:
            t += step
            flush()
    w.close()
    return cam.base_T_depth(), cam.rgb_from_depth().matrix(), corrupted


@pytest.fixture(scope="module")
def marker_session(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    path = tmp_path_factory.mktemp("cr") / "cr.mcap"
    return (path, *_record_marker_session(path))


def test_camera_robot_from_a_recording_rejects_wrong_detections(marker_session) -> None:  # type: ignore[no-untyped-def]
    path, base_T_depth, rgb_T_depth, corrupted = marker_session
    arm = ArmModel.from_config(load_robot_config(ROBOT))
    proc = CameraRobotProcedure("cam", arm, 0.015, rgb_T_depth=rgb_T_depth)
    sol = solve_recording(proc, path)
    cam, _, used = proc.point_pairs()
    bad = np.array([ob.stamp_ns in corrupted and ob.marker == 0 for ob in used])
    assert 0.04 < bad.mean() < 0.15, bad.mean()  # about 5 % of the points are wrong
    fit = np.array(sol.result["base_T_camera"])
    dt, dr = _pose_error(fit, base_T_depth)
    assert dt < MARKER_SESSION_DT_M and dr < 0.2, (dt, dr)
    residuals = np.array(sol.result["rigid_residuals_m"])
    assert np.all(residuals[bad] > 0.01)  # every wrong detection rejected
    assert sol.result["inliers"] == len(cam) - int(bad.sum())
    # Side by side: [HRI-3D]'s affine least squares on the same points, outliers included.
    da, _ = _pose_error(np.array(sol.result["affine_M"]), base_T_depth)
    assert da > dt and float(sol.result["affine_orthonormality_error"]) > 0.01  # type: ignore[arg-type]


def test_camera_robot_cli_with_a_registration_file(marker_session, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    path, base_T_depth, rgb_T_depth, _ = marker_session
    write_calibration(
        tmp_path / "reg.json", "registration", {"rgb_T_depth": rgb_T_depth.tolist()}, {}
    )
    r = _cli(
        "calibrate",
        "camera-robot",
        "--mcap",
        str(path),
        "--camera",
        "cam",
        "--robot",
        str(ROBOT),
        "--registration",
        str(tmp_path / "reg.json"),
        "--out",
        str(tmp_path / "cr.json"),
    )
    assert r.returncode == 0, r.stderr
    assert "affine ([HRI-3D] eqs. 9-12)" in r.stdout and "inliers" in r.stdout
    doc = json.loads((tmp_path / "cr.json").read_text())
    assert doc["kind"] == "camera-robot"
    dt, dr = _pose_error(np.array(doc["result"]["base_T_camera"]), base_T_depth)
    assert dt < MARKER_SESSION_DT_M and dr < 0.2, (dt, dr)


# --- bad input: one line, exit code 2, never a matrix -------------------------------------


def _one_line_error(r: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    for n in needles:
        assert n in r.stderr, r.stderr
    assert "[[" not in r.stdout + r.stderr  # no matrix


def test_bad_recordings_give_one_clear_line(board_image: NDArray[np.uint8], tmp_path: Path) -> None:
    empty = tmp_path / "empty.mcap"
    McapRecorder(empty).close()
    reg = ["calibrate", "registration", "--board", BOARD, "--camera", "k", "--mcap"]
    _one_line_error(_cli(*reg, str(empty)), f"{empty}: empty recording")
    _one_line_error(_cli(*reg, str(tmp_path / "nope.mcap")), "nope.mcap: no such file")
    not_mcap = tmp_path / "x.mcap"
    not_mcap.write_text("hello")
    _one_line_error(_cli(*reg, str(not_mcap)), "not an MCAP file")
    # A recording without the IR stream: names the stream and the cameras it does hold.
    _record_board_pairs(tmp_path / "reg.mcap", board_image, n=4)
    r = _cli(
        "calibrate",
        "registration",
        "--board",
        BOARD,
        "--camera",
        "other",
        "--mcap",
        str(tmp_path / "reg.mcap"),
    )
    _one_line_error(
        r, "no messages on camera/other/rgb, camera/other/ir", "cameras in the recording: k"
    )
    # IR images of another size than the IR camera_info says.
    _record_board_pairs(tmp_path / "size.mcap", board_image, n=4, ir_size=(320, 240))
    r = _cli(*reg, str(tmp_path / "size.mcap"))
    _one_line_error(r, "camera/k/ir", "320x240", "640x480", "mismatched image sizes")


def test_bad_input_to_the_procedures(board_image: NDArray[np.uint8], tmp_path: Path) -> None:
    # No board in the IR images: the count of views with the board in both is the problem.
    from sensors.kinect import KINECT_V1_DEPTH, KINECT_V1_RGB

    w = _Writer(tmp_path / "noboard.mcap")
    blank = np.full((480, 640), 90, dtype=np.uint8)
    for i in range(4):
        w.put("camera/k/ir", _mono(i, "k_depth", blank), i)
        w.put("camera/k/rgb", _mono(i, "k_rgb", blank), i)
        w.put("camera/k/camera_info", camera_info_message(KINECT_V1_DEPTH, i, "k"), i)
        w.put("camera/k/rgb_camera_info", camera_info_message(KINECT_V1_RGB, i, "k"), i)
    w.close()
    r = _cli(
        "calibrate",
        "registration",
        "--board",
        BOARD,
        "--camera",
        "k",
        "--mcap",
        str(tmp_path / "noboard.mcap"),
    )
    _one_line_error(r, "0 view pairs with the board in both", "need at least 3")
    # Hand-eye: joint states that do not name the robot's joints.
    w = _Writer(tmp_path / "joints.mcap")
    w.put("robot/joint_state", JointState(stamp_ns=0, names=("a", "b"), position_rad=(0.0, 0.0)), 0)
    w.put("camera/k/rgb", _mono(0, "k_rgb", blank), 0)
    w.close()
    r = _cli(
        "calibrate",
        "handeye",
        "--mcap",
        str(tmp_path / "joints.mcap"),
        "--camera",
        "k",
        "--board",
        BOARD,
        "--robot",
        str(ROBOT),
    )
    _one_line_error(r, "joints.mcap:robot/joint_state:names:", "lacks the robot's joints")
    r = _cli("calibrate", "handeye", "--mcap", str(tmp_path / "joints.mcap"), "--board", BOARD)
    _one_line_error(r, "with --mcap, --camera must be given")
    r = _cli(
        "calibrate",
        "camera-robot",
        "--mcap",
        str(tmp_path / "joints.mcap"),
        "--camera",
        "k",
        "--robot",
        str(tmp_path / "none.toml"),
    )
    _one_line_error(r, "none.toml: no such robot config")
    # Too few / collinear points go through the same fits (tested in test_calibration.py);
    # here the procedure's own count: a camera-robot session with no still frame.
    arm = ArmModel.from_config(load_robot_config(ROBOT))
    proc = CameraRobotProcedure("k", arm, 0.015)
    with pytest.raises(CalibrationError, match="no messages on robot/joint_state"):
        proc.solve()


# --- online: the same procedures fed from the bus ------------------------------------------


def _calibration_node(bus, tmp_path: Path, **settings: object):  # type: ignore[no-untyped-def]
    from services.calibration.node import CalibrationNode, CalibrationSettings
    from services.runtime import ServiceContext

    s = msgspec.convert({"out": str(tmp_path / "cal.json")} | settings, CalibrationSettings)
    ctx = ServiceContext(
        cell_id="c",
        instance="calibration",
        kind="calibration",
        host="h",
        settings=s,
        heartbeat_period_s=0.1,
        queue_depth=16,
        config_dir=CONFIGS_DIR,
    )
    return CalibrationNode(ctx, bus)


def test_online_registration_through_the_node_loop(
    board_image: NDArray[np.uint8], tmp_path: Path
) -> None:
    import threading

    from bus import InMemoryBus
    from bus.mcap_reader import RecordingReader

    from ..conftest import wait_until

    truth = _record_board_pairs(tmp_path / "reg.mcap", board_image, n=8)
    bus = InMemoryBus("c")
    node = _calibration_node(
        bus, tmp_path, procedure="registration", camera="k", board=BOARD, samples=6, every_s=0.1
    )
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
    thread.start()
    try:
        for m in RecordingReader(tmp_path / "reg.mcap").messages():
            bus.publish_raw(m.key, m.data, m.encoding)
            if m.key.endswith("/ir"):
                time.sleep(0.15)  # the node keeps only the freshest few images per key
        wait_until(lambda: node.core.done, 20.0, "the registration to be written")
        wait_until(
            lambda: any(
                b"done: wrote" in s.payload
                for s in bus.published
                if s.key == "hricell/c/health/calibration"
            ),
            5.0,
            "a heartbeat saying it is done",
        )
    finally:
        stop.set()
        thread.join(5.0)
    doc = json.loads((tmp_path / "cal.json").read_text())
    assert doc["kind"] == "registration" and doc["source"]["online"] == "bus"
    dt, dr = _pose_error(np.array(doc["result"]["rgb_T_depth"]), truth)
    assert dt < 0.002 and dr < 0.2, (dt, dr)


def test_online_camera_robot_node(marker_session, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    from bus import InMemoryBus
    from bus.mcap_reader import RecordingReader

    path, base_T_depth, rgb_T_depth, _ = marker_session
    write_calibration(
        tmp_path / "reg.json", "registration", {"rgb_T_depth": rgb_T_depth.tolist()}, {}
    )
    node = _calibration_node(
        InMemoryBus("c"),
        tmp_path,
        procedure="camera-robot",
        camera="cam",
        registration=str(tmp_path / "reg.json"),
        samples=120,
        every_s=0.0,
    )
    codec = Codec()
    wanted = {f"hricell/c/{s}": t for s, t in node.core.procedure.inputs().items()}
    for m in RecordingReader(path).messages():
        if m.key in wanted:
            node.on_message(m.key, codec.decode(m.data, wanted[m.key]))
        if node.core.done:
            break
    assert node.core.done, node.status()
    doc = json.loads((tmp_path / "cal.json").read_text())
    dt, dr = _pose_error(np.array(doc["result"]["base_T_camera"]), base_T_depth)
    # From the first 120 points only.
    assert dt < 1.5 * MARKER_SESSION_DT_M and dr < 0.3, (dt, dr)


def test_online_node_reports_bad_input(tmp_path: Path) -> None:
    from bus import InMemoryBus

    node = _calibration_node(
        InMemoryBus("c"), tmp_path, procedure="handeye", camera="k", board=BOARD, samples=3
    )
    node.on_message(
        "hricell/c/robot/joint_state", JointState(stamp_ns=0, names=("a",), position_rad=(0.0,))
    )
    status, detail = node.status()
    assert status == "degraded" and "lacks the robot's joints" in detail
    with pytest.raises(CalibrationError, match="board: needed by the registration"):
        _calibration_node(InMemoryBus("c"), tmp_path, procedure="registration", camera="k")


def test_online_registration_over_zenoh(
    board_image: NDArray[np.uint8], tmp_path: Path, port: int
) -> None:
    from bus import BusConfig, ZenohBus
    from bus.mcap_reader import RecordingReader

    from ..conftest import hricell

    truth = _record_board_pairs(tmp_path / "reg.mcap", board_image, n=6)
    msgs = list(RecordingReader(tmp_path / "reg.mcap").messages())
    endpoint = f"tcp/127.0.0.1:{port}"
    bus = ZenohBus(BusConfig(mode="peer", listen=(endpoint,), connect=()), "c")
    out = tmp_path / "online.json"
    proc = hricell(
        "calibrate",
        "online",
        "registration",
        "--camera",
        "k",
        "--board",
        BOARD,
        # Every recorded view: which 4 of the 6 a timed run collects varies, and
        # some subsets of 4 give 2.5 mm (a fresh-clone run failed so).
        "--samples",
        "6",
        "--every-s",
        "0.1",
        "--out",
        str(out),
        "--timeout",
        "60",
        "--cell",
        "c",
        "--connect",
        endpoint,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 90
        while proc.poll() is None and time.monotonic() < deadline:
            for m in msgs:  # again and again until the calibration has what it needs
                bus.publish_raw(m.key, m.data, m.encoding)
                time.sleep(0.02)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        bus.close()
    assert proc.returncode == 0, stderr
    assert b"mean pixel gap" in stdout
    doc = json.loads(out.read_text())
    dt, dr = _pose_error(np.array(doc["result"]["rgb_T_depth"]), truth)
    assert dt < 0.002 and dr < 0.2, (dt, dr)
