"""Calibration procedures as pure cores: messages in (``add``), a calibration out (``solve``).

The same objects run offline (messages read from an MCAP recording,
:mod:`tools.calibrate.offline`) and online (messages from the bus,
:mod:`services.calibration.node`). Each names the streams it reads relative to
the cell (``camera/<name>/rgb``, ``robot/joint_state``). A frame that cannot be
used (no board in it, the robot moving) is counted with the reason, never raised;
input that makes the whole procedure meaningless (an image whose size disagrees
with its camera_info, joint states without the robot's joints) raises
:class:`CalibrationError` naming the stream.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from bus.errors import CalibrationError
from bus.messages import CameraInfo, JointState, Message, RawImage
from kinematics.model import ArmModel
from sensors.calibration.board import BoardSpec, Detection, detect
from sensors.calibration.frames import JointTrack, depth_m, grey_image, intrinsics_of, rgb_image
from sensors.calibration.handeye import handeye, handeye_board_on_robot
from sensors.calibration.registration import board_pose, estimate_rgb_T_depth, pixel_gaps
from sensors.calibration.rigid import affine_fit, ransac_rigid_fit
from sensors.pinhole import Intrinsics

__all__ = [
    "CameraRobotProcedure",
    "HandEyeProcedure",
    "Procedure",
    "RegistrationProcedure",
    "Solution",
]

Array = NDArray[np.float64]
Mount = Literal["camera-on-robot", "board-on-robot"]


@dataclass(frozen=True)
class Solution:
    """A solved calibration.

    Attributes:
        kind: The calibration file's kind (``registration``, ``handeye``, ``camera-robot``).
        result: JSON-ready result.
        report: Lines for the user (figures, warnings).
    """

    kind: str
    result: dict[str, object]
    report: list[str]


@dataclass
class _Counts:
    used: int = 0
    rejected: Counter[str] = field(default_factory=Counter)

    def reject(self, why: str) -> None:
        self.rejected[why] += 1

    def lines(self, what: str) -> list[str]:
        return [f"  {n} {what} left out: {why}" for why, n in self.rejected.most_common()]


class Procedure:
    """Base of the procedures: the streams read and how far collection is."""

    kind = ""

    def __init__(self, camera: str) -> None:
        self.camera = camera
        self.counts = _Counts()
        self.messages: Counter[str] = Counter()
        self.sizes: dict[str, set[tuple[int, int]]] = {}

    def stream(self, suffix: str) -> str:
        """``camera/<camera>/<suffix>``."""
        return f"camera/{self.camera}/{suffix}"

    def inputs(self) -> dict[str, type[Message]]:
        """Stream (relative to the cell) -> message type."""
        raise NotImplementedError

    def add(self, stream: str, msg: Message) -> None:
        """Feed one message of one of :meth:`inputs`' streams."""
        self.messages[stream] += 1
        if isinstance(msg, RawImage):
            self.sizes.setdefault(stream, set()).add((msg.width, msg.height))
        self._add(stream, msg)

    def _add(self, stream: str, msg: Message) -> None:
        raise NotImplementedError

    def samples(self) -> int:
        """Usable samples (views, frames) collected so far."""
        raise NotImplementedError

    def solve(self) -> Solution:
        """The calibration from what was collected.

        Raises:
            CalibrationError: Too little or degenerate input.
        """
        raise NotImplementedError

    def check_sizes(self, stream: str, k: Intrinsics) -> None:
        """Raise if the images of ``stream`` differ in size or from their intrinsics."""
        sizes = self.sizes.get(stream, set())
        if len(sizes) > 1:
            raise CalibrationError(f"{stream}: images have different sizes {sorted(sizes)}")
        for size in sizes:
            _check_size(stream, size, k)

    def require(self, *streams: str) -> None:
        """Raise if a needed stream brought no message at all."""
        missing = [s for s in streams if not self.messages[s]]
        if missing:
            raise CalibrationError(f"no messages on {', '.join(missing)}")


def _check_size(stream: str, size: tuple[int, int], k: Intrinsics) -> None:
    if size != (k.width, k.height):
        raise CalibrationError(
            f"{stream}: images are {size[0]}x{size[1]} but the camera's intrinsics are for "
            f"{k.width}x{k.height}; mismatched image sizes"
        )


def _pose_text(t: Array) -> str:
    p = t[:3, 3] * 1000
    return f"({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm"


class _Intrinsics:
    """Intrinsics of a camera: given, or the latest camera_info of its stream."""

    def __init__(self, stream: str, given: Intrinsics | None) -> None:
        self.stream = stream
        self.given = given
        self.latest: Intrinsics | None = None

    def update(self, msg: CameraInfo) -> None:
        self.latest = intrinsics_of(msg, self.stream)

    @property
    def known(self) -> bool:
        return self.given is not None or self.latest is not None

    def get(self) -> Intrinsics:
        k = self.given or self.latest
        if k is None:
            raise CalibrationError(
                f"{self.stream}: no intrinsics (no camera_info message and none given)"
            )
        return k


class RegistrationProcedure(Procedure):
    """RGB <-> depth registration from board views seen by the IR and the colour camera.

    Args:
        spec: The board.
        camera: Camera name.
        k_rgb: Colour intrinsics (else from ``rgb_camera_info``).
        k_ir: IR/depth intrinsics (else from ``camera_info``; IR and depth are one sensor).
        max_pair_gap_s: An IR and an RGB frame further apart than this are not a pair.
        min_views: Pairs needed.
    """

    kind = "registration"

    def __init__(
        self,
        spec: BoardSpec,
        camera: str,
        k_rgb: Intrinsics | None = None,
        k_ir: Intrinsics | None = None,
        max_pair_gap_s: float = 0.05,
        min_views: int = 3,
    ) -> None:
        super().__init__(camera)
        self.spec = spec
        self.k_rgb = _Intrinsics(self.stream("rgb_camera_info"), k_rgb)
        self.k_ir = _Intrinsics(self.stream("camera_info"), k_ir)
        self.max_pair_gap_ns = int(max_pair_gap_s * 1e9)
        self.min_views = min_views
        self.views: dict[str, list[tuple[int, Detection]]] = {"rgb": [], "ir": []}

    def inputs(self) -> dict[str, type[Message]]:
        return {
            self.stream("rgb"): RawImage,
            self.stream("ir"): RawImage,
            self.stream("camera_info"): CameraInfo,
            self.stream("rgb_camera_info"): CameraInfo,
        }

    def add_view(self, which: str, stamp_ns: int, image: NDArray[np.uint8], name: str) -> None:
        """Add an image (``which`` = ``rgb`` or ``ir``) taken at ``stamp_ns``."""
        try:
            self.views[which].append((stamp_ns, detect(self.spec, image, name)))
        except CalibrationError:
            self.counts.reject(f"board not found in the {which} image")

    def _add(self, stream: str, msg: Message) -> None:
        if isinstance(msg, CameraInfo):
            (self.k_rgb if stream.endswith("rgb_camera_info") else self.k_ir).update(msg)
        elif isinstance(msg, RawImage):
            which = "ir" if stream.endswith("/ir") else "rgb"
            name = f"{stream}@{msg.stamp_ns}"
            self.add_view(which, msg.stamp_ns, grey_image(msg, stream), name)

    def _pairs(self) -> list[tuple[Detection, Detection]]:
        rgb = sorted(self.views["rgb"], key=lambda sv: sv[0])
        stamps = np.array([s for s, _ in rgb], dtype=np.int64)
        pairs: list[tuple[Detection, Detection]] = []
        for stamp, ir in self.views["ir"]:
            if not len(stamps):
                break
            i = int(np.argmin(np.abs(stamps - stamp)))
            if abs(int(stamps[i]) - stamp) > self.max_pair_gap_ns:
                self.counts.reject("no colour frame with the board close enough in time")
                continue
            name = f"pair{len(pairs)}"
            rgb_view = dataclasses.replace(rgb[i][1], name=name)
            pairs.append((rgb_view, dataclasses.replace(ir, name=name)))
        return pairs

    def samples(self) -> int:
        return min(len(self.views["rgb"]), len(self.views["ir"]))

    def solve(self) -> Solution:
        k_rgb, k_ir = self.k_rgb.get(), self.k_ir.get()
        for which, k in (("rgb", k_rgb), ("ir", k_ir)):
            self.check_sizes(self.stream(which), k)
            for _, view in self.views[which]:  # folders of images: no stream
                _check_size(view.name, view.image_size, k)
        pairs = self._pairs()
        if len(pairs) < self.min_views:
            raise CalibrationError(
                f"{len(pairs)} view pairs with the board in both the IR and the colour image "
                f"(rgb {len(self.views['rgb'])}, ir {len(self.views['ir'])} views with the board); "
                f"need at least {self.min_views}"
            )
        res = estimate_rgb_T_depth([p[0] for p in pairs], [p[1] for p in pairs], k_rgb, k_ir)
        gaps = pixel_gaps(pairs, k_rgb, k_ir, res.rgb_T_depth)
        t = res.rgb_T_depth[:3, 3] * 1000
        s = res.translation_std_m * 1000
        report = [
            f"registration from {len(pairs)} view pairs: depth camera at ({t[0]:.1f}, {t[1]:.1f}, "
            f"{t[2]:.1f}) mm in the colour camera frame (per-view spread {s[0]:.1f} / {s[1]:.1f} "
            f"/ {s[2]:.1f} mm)",
            f"mean pixel gap at the board corners: before {gaps.mean_before_px:.2f} px, "
            f"after {gaps.mean_after_px:.2f} px",
            *self.counts.lines("frames"),
        ]
        result: dict[str, object] = {
            "rgb_T_depth": res.rgb_T_depth.tolist(),
            "translation_std_m": res.translation_std_m.tolist(),
            "views_used": len(pairs),
            "mean_gap_before_px": gaps.mean_before_px,
            "mean_gap_after_px": gaps.mean_after_px,
            "per_view_gap_after_px": gaps.after_px,
            "rgb_intrinsics": _k_json(k_rgb),
            "depth_intrinsics": _k_json(k_ir),
        }
        return Solution(self.kind, result, report)


def _k_json(k: Intrinsics) -> dict[str, object]:
    return {
        "width": k.width,
        "height": k.height,
        "fx": k.fx,
        "fy": k.fy,
        "cx": k.cx,
        "cy": k.cy,
        "dist": list(k.dist),
    }


class _RobotFrames(Procedure):
    """Camera frames paired with the robot's joints at their stamps (only while still)."""

    def __init__(
        self,
        camera: str,
        arm: ArmModel,
        max_joint_speed_rad_s: float,
        still_window_s: float,
    ) -> None:
        super().__init__(camera)
        self.arm = arm
        self.track = JointTrack(tuple(j.name for j in arm.config.joints), "robot/joint_state")
        self.max_speed = max_joint_speed_rad_s
        self.window_ns = int(still_window_s * 1e9)

    def joints_at(self, stamp_ns: int) -> Array | None:
        """The joints at a frame's stamp, or None (counted) if unknown or moving."""
        q = self.track.at(stamp_ns)
        if q is None:
            self.counts.reject("no joint state around the frame's stamp")
            return None
        if self.track.speed(stamp_ns, self.window_ns) > self.max_speed:
            self.counts.reject(f"robot moving (> {self.max_speed} rad/s)")
            return None
        return q


class HandEyeProcedure(_RobotFrames):
    """Hand-eye (AX = XB) from board views and the joint states at their stamps.

    Args:
        spec: The board.
        camera: Camera name.
        arm: The robot (forward kinematics to the flange).
        mount: ``camera-on-robot`` (static board) or ``board-on-robot`` (static camera).
        image: Which image stream shows the board (``rgb`` or ``ir``).
        k: The camera's intrinsics (else from its camera_info).
        max_joint_speed_rad_s: Frames while a joint moves faster are left out.
        still_window_s: ... within this time of the frame's stamp.
        max_reprojection_px: Views whose board pose fits worse are left out.
    """

    kind = "handeye"

    def __init__(
        self,
        spec: BoardSpec,
        camera: str,
        arm: ArmModel,
        mount: Mount = "board-on-robot",
        image: str = "rgb",
        k: Intrinsics | None = None,
        max_joint_speed_rad_s: float = 0.05,
        still_window_s: float = 0.1,
        max_reprojection_px: float = 2.0,
    ) -> None:
        super().__init__(camera, arm, max_joint_speed_rad_s, still_window_s)
        if mount not in ("camera-on-robot", "board-on-robot"):
            raise CalibrationError(f"mount = {mount!r}; allowed: camera-on-robot, board-on-robot")
        self.spec = spec
        self.mount = mount
        self.image = image
        info = "rgb_camera_info" if image == "rgb" else "camera_info"
        self.k = _Intrinsics(self.stream(info), k)
        self.max_reprojection_px = max_reprojection_px
        self.views: list[tuple[int, Detection]] = []

    def inputs(self) -> dict[str, type[Message]]:
        info = "rgb_camera_info" if self.image == "rgb" else "camera_info"
        return {
            self.stream(self.image): RawImage,
            self.stream(info): CameraInfo,
            "robot/joint_state": JointState,
        }

    def _add(self, stream: str, msg: Message) -> None:
        if isinstance(msg, JointState):
            self.track.add(msg)
        elif isinstance(msg, CameraInfo):
            self.k.update(msg)
        elif isinstance(msg, RawImage):
            name = f"{stream}@{msg.stamp_ns}"
            try:
                self.views.append((msg.stamp_ns, detect(self.spec, grey_image(msg, stream), name)))
            except CalibrationError as exc:
                if "board not found" not in exc.problem:
                    raise
                self.counts.reject("board not found")

    def samples(self) -> int:
        return len(self.views)

    def solve(self) -> Solution:
        self.require("robot/joint_state", self.stream(self.image))
        k = self.k.get()
        self.check_sizes(self.stream(self.image), k)
        base_T_flange, camera_T_board = [], []
        for stamp, view in self.views:
            q = self.joints_at(stamp)
            if q is None:
                continue
            pose = board_pose(view, k)
            if _reprojection_px(view, pose, k) > self.max_reprojection_px:
                limit = self.max_reprojection_px
                self.counts.reject(f"board pose reprojects worse than {limit} px")
                continue
            base_T_flange.append(self.arm.fk(q, "flange"))
            camera_T_board.append(pose)
        if len(base_T_flange) < 3:
            raise CalibrationError(
                f"{len(base_T_flange)} still robot poses with the board seen; need at least 3 "
                f"({len(self.views)} views with the board, {len(self.track)} joint states)"
            )
        report = [f"hand-eye ({self.mount}) from {len(base_T_flange)} still poses:"]
        if self.mount == "camera-on-robot":
            r = handeye(base_T_flange, camera_T_board)
            s = r.spread_std_m * 1000
            report += [
                f"  camera at {_pose_text(r.flange_T_camera)} on the flange",
                f"  board in the base frame: spread (std) x {s[0]:.2f} y {s[1]:.2f} "
                f"z {s[2]:.2f} mm",
            ]
            result = r.to_json()
        else:
            b = handeye_board_on_robot(base_T_flange, camera_T_board)
            s = b.spread_std_m * 1000
            report += [
                f"  camera at {_pose_text(b.base_T_camera)} in the base frame",
                f"  board at {_pose_text(b.flange_T_board)} on the flange; spread (std) "
                f"x {s[0]:.2f} y {s[1]:.2f} z {s[2]:.2f} mm",
            ]
            result = b.to_json()
        result |= {"mount": self.mount, "camera_frame": f"{self.camera}_{self.image}"}
        return Solution(self.kind, result, report + self.counts.lines("frames"))


def _reprojection_px(view: Detection, camera_T_board: Array, k: Intrinsics) -> float:
    from sensors.pinhole import project

    obj = view.object_points.reshape(-1, 3).astype(float)
    p = obj @ camera_T_board[:3, :3].T + camera_T_board[:3, 3]
    u, v = project(k, p)
    img = view.image_points.reshape(-1, 2)
    return float(np.sqrt(np.mean((u - img[:, 0]) ** 2 + (v - img[:, 1]) ** 2)))


@dataclass(frozen=True)
class MarkerObservation:
    """One marker centre measured in the depth camera frame at a frame's stamp."""

    stamp_ns: int
    marker: int
    p_camera_m: Array


class CameraRobotProcedure(_RobotFrames):
    """Camera <-> robot base from the tool's markers: seen in RGB-D frames, known from the
    joint states through forward kinematics. Rigid + RANSAC and the seed's affine fit.

    Args:
        camera: Camera name.
        arm: The robot; its config's ``[markers]`` are the points.
        marker_radius_m: Marker sphere radius.
        rgb_T_depth: Registration of the colour and depth cameras (a registration
            calibration's result; identity for a depth stream aligned to the colour one).
        k_depth: Depth intrinsics (else from ``camera_info``).
        k_rgb: Colour intrinsics (else from ``rgb_camera_info``).
        threshold_m: RANSAC inlier threshold.
        max_joint_speed_rad_s: Frames while a joint moves faster are left out.
        still_window_s: ... within this time of the frame's stamp.
        max_pair_gap_s: A colour and a depth frame further apart are not one frame.
    """

    kind = "camera-robot"

    def __init__(
        self,
        camera: str,
        arm: ArmModel,
        marker_radius_m: float,
        rgb_T_depth: Array | None = None,
        k_depth: Intrinsics | None = None,
        k_rgb: Intrinsics | None = None,
        threshold_m: float = 0.01,
        max_joint_speed_rad_s: float = 0.05,
        still_window_s: float = 0.1,
        max_pair_gap_s: float = 0.02,
    ) -> None:
        super().__init__(camera, arm, max_joint_speed_rad_s, still_window_s)
        m = arm.config.markers
        if m is None:
            raise CalibrationError(
                f"robot config {arm.config.name}:markers: none; the procedure needs the "
                "markers' positions on the tool"
            )
        self.tool_markers = np.array([m.p1_m, m.p2_m, m.p3_m])
        self.radius = marker_radius_m
        self.rgb_T_depth = np.eye(4) if rgb_T_depth is None else np.asarray(rgb_T_depth)
        self.k_depth = _Intrinsics(self.stream("camera_info"), k_depth)
        self.k_rgb = _Intrinsics(self.stream("rgb_camera_info"), k_rgb)
        self.threshold_m = threshold_m
        self.max_pair_gap_ns = int(max_pair_gap_s * 1e9)
        self._pending: dict[str, list[RawImage]] = {"rgb": [], "depth": []}
        self._waiting: list[tuple[RawImage, RawImage]] = []
        self.frames = 0
        self.observations: list[MarkerObservation] = []

    def inputs(self) -> dict[str, type[Message]]:
        return {
            self.stream("rgb"): RawImage,
            self.stream("depth"): RawImage,
            self.stream("camera_info"): CameraInfo,
            self.stream("rgb_camera_info"): CameraInfo,
            "robot/joint_state": JointState,
        }

    def _add(self, stream: str, msg: Message) -> None:
        if isinstance(msg, JointState):
            self.track.add(msg)
        elif isinstance(msg, CameraInfo):
            (self.k_rgb if stream.endswith("rgb_camera_info") else self.k_depth).update(msg)
            self._drain()
        elif isinstance(msg, RawImage):
            which = "depth" if stream.endswith("/depth") else "rgb"
            other = self._pending["rgb" if which == "depth" else "depth"]
            match = min(other, key=lambda m: abs(m.stamp_ns - msg.stamp_ns), default=None)
            if match is not None and abs(match.stamp_ns - msg.stamp_ns) <= self.max_pair_gap_ns:
                other.remove(match)
                rgb, depth = (msg, match) if which == "rgb" else (match, msg)
                self._waiting.append((rgb, depth))
                del self._waiting[:-8]
                self._drain()
            else:
                mine = self._pending[which]
                mine.append(msg)
                del mine[:-4]  # a frame whose partner never comes is not kept forever

    def _drain(self) -> None:
        # A frame can come before its camera_info: measure it once both are known.
        if self._waiting and self.k_depth.known and self.k_rgb.known:
            for rgb, depth in self._waiting:
                self._measure(rgb, depth)
            self._waiting.clear()

    def _measure(self, rgb: RawImage, depth: RawImage) -> None:
        from services.calibration.markers import marker_centres

        k_depth, k_rgb = self.k_depth.get(), self.k_rgb.get()
        _check_size(self.stream("depth"), (depth.width, depth.height), k_depth)
        _check_size(self.stream("rgb"), (rgb.width, rgb.height), k_rgb)
        self.frames += 1
        centres = marker_centres(
            rgb_image(rgb, self.stream("rgb")),
            depth_m(depth, self.stream("depth")),
            k_depth,
            k_rgb,
            self.rgb_T_depth,
            self.radius,
        )
        seen = [(i, c) for i, c in enumerate(centres) if c is not None]
        if not seen:
            self.counts.reject("no marker seen")
        for i, c in seen:
            self.observations.append(MarkerObservation(depth.stamp_ns, i, c))

    def samples(self) -> int:
        return len(self.observations)

    def point_pairs(self) -> tuple[Array, Array, list[MarkerObservation]]:
        """(camera points, base points, their observations) of the still frames."""
        cam, base, used = [], [], []
        by_stamp: dict[int, list[MarkerObservation]] = {}
        for ob in self.observations:
            by_stamp.setdefault(ob.stamp_ns, []).append(ob)
        for stamp, obs in by_stamp.items():
            q = self.joints_at(stamp)
            if q is None:
                continue
            tool = self.arm.fk(q, "tool")
            markers = self.tool_markers @ tool[:3, :3].T + tool[:3, 3]
            for ob in obs:
                cam.append(ob.p_camera_m)
                base.append(markers[ob.marker])
                used.append(ob)
        return np.array(cam).reshape(-1, 3), np.array(base).reshape(-1, 3), used

    def solve(self) -> Solution:
        self.require("robot/joint_state", self.stream("rgb"), self.stream("depth"))
        if self.frames == 0:
            raise CalibrationError(
                f"{self.stream('rgb')} and {self.stream('depth')}: no colour and depth frames "
                "close enough in time to pair"
            )
        cam, base, _ = self.point_pairs()
        if len(cam) < 4:
            raise CalibrationError(
                f"{len(cam)} marker points from still robot poses ({self.frames} frames, "
                f"{len(self.observations)} markers seen); need at least 4"
            )
        rigid = ransac_rigid_fit(cam, base, threshold_m=self.threshold_m)
        out: dict[str, object] = {
            "base_T_camera": rigid.matrix.tolist(),
            "camera_frame": f"{self.camera}_depth",
            "rigid_rms_m": rigid.rms_m,
            "inliers": int(rigid.inliers.sum()),
            "points": len(cam),
            "rigid_residuals_m": rigid.residuals_m.tolist(),
        }
        report = [
            f"camera-robot from {len(cam)} marker points ({self.frames} frames): rigid (RANSAC) "
            f"{int(rigid.inliers.sum())}/{len(cam)} inliers, RMS {rigid.rms_m * 1000:.2f} mm",
            f"  depth camera at {_pose_text(rigid.matrix)} in the base frame",
        ]
        try:
            aff = affine_fit(cam, base)
            rms = float(np.sqrt(np.mean(aff.residuals_m**2)))
            out |= {
                "affine_M": aff.matrix.tolist(),
                "affine_rms_m": rms,
                "affine_orthonormality_error": aff.orthonormality_error,
            }
            report.append(
                f"  affine ([HRI-3D] eqs. 9-12): RMS {rms * 1000:.2f} mm, |M^T M - I| = "
                f"{aff.orthonormality_error:.4f} (0 for a rotation)"
            )
            if aff.orthonormality_error > 0.01:
                report.append("  warning: the affine fit is far from a rotation; use the rigid fit")
        except CalibrationError as exc:
            report.append(f"  affine ([HRI-3D] eqs. 9-12): not computed: {exc.problem}")
        return Solution(self.kind, out, report + self.counts.lines("frames"))
