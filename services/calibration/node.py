"""Online calibration: a thin node feeding live camera and joint-state streams to the same
procedure cores the offline commands use, and writing the same calibration file.

``[services.<name>] kind = "calibration"`` in a cell config, or ``hricell calibrate
online PROCEDURE ...``. The node takes at most one image per stream every
``every_s`` (by sensor stamp, so an IR and a colour frame of one moment are taken
together), solves once ``samples`` are collected, and writes ``out``; a failed
solve (too few still poses, degenerate views) is retried after another quarter of
``samples``. Its heartbeat says how far it is.
"""

from __future__ import annotations

import threading
from collections import deque
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from bus import BaseBus
from bus.calibration_file import read_calibration, write_calibration
from bus.errors import CalibrationError
from bus.messages import JointState, Message, RawImage
from sensors.calibration.board import BoardSpec
from services.calibration.procedures import (
    CameraRobotProcedure,
    HandEyeProcedure,
    Procedure,
    RegistrationProcedure,
    Solution,
)
from services.runtime.node import Node, Outputs, ServiceContext

__all__ = ["CalibrationCore", "CalibrationNode", "CalibrationSettings", "build_procedure"]


class CalibrationSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<name>]`` of kind ``calibration``.

    Attributes:
        procedure: ``registration``, ``handeye`` or ``camera-robot``.
        camera: Camera name (``camera/<camera>/...`` keys).
        out: Calibration file to write (relative to the cell config).
        board: ChArUco board spec (registration, handeye).
        robot: Robot config (handeye, camera-robot; relative to the cell config).
        samples: Views (registration, handeye) or marker points (camera-robot) to collect.
        every_s: Shortest time between two images taken from one stream, seconds.
        mount: Hand-eye: ``board-on-robot`` or ``camera-on-robot``.
        image: Hand-eye: the image stream showing the board (``rgb`` or ``ir``).
        registration: Camera-robot: registration file with ``rgb_T_depth`` ("" = aligned).
        marker_radius_m: Camera-robot: marker sphere radius.
        threshold_m: Camera-robot: RANSAC inlier threshold.
        max_joint_speed_rad_s: Frames while a joint moves faster are not used.
    """

    procedure: Literal["registration", "handeye", "camera-robot"]
    camera: str
    out: str
    board: str = ""
    robot: str = "robots/lrmate200ib_opw.toml"
    samples: Annotated[int, msgspec.Meta(ge=3)] = 20
    every_s: Annotated[float, msgspec.Meta(ge=0.0)] = 0.5
    mount: Literal["board-on-robot", "camera-on-robot"] = "board-on-robot"
    image: Literal["rgb", "ir"] = "rgb"
    registration: str = ""
    marker_radius_m: Annotated[float, msgspec.Meta(gt=0.0)] = 0.015
    threshold_m: Annotated[float, msgspec.Meta(gt=0.0)] = 0.01
    max_joint_speed_rad_s: Annotated[float, msgspec.Meta(gt=0.0)] = 0.05


def build_procedure(settings: CalibrationSettings, base_dir: Path) -> Procedure:
    """The procedure core of ``settings``; relative paths resolve against ``base_dir``.

    Raises:
        CalibrationError: A missing board spec, robot config or registration file.
    """
    from kinematics import ArmModel, load_robot_config

    def path(p: str) -> Path:
        return Path(p) if Path(p).is_absolute() else base_dir / p

    def board() -> BoardSpec:
        if not settings.board:
            raise CalibrationError(f"board: needed by the {settings.procedure} procedure")
        return BoardSpec.parse(settings.board)

    if settings.procedure == "registration":
        return RegistrationProcedure(board(), settings.camera)
    robot = path(settings.robot)
    if not robot.is_file():
        raise CalibrationError(f"robot: {robot}: no such robot config")
    arm = ArmModel.from_config(load_robot_config(robot))
    if settings.procedure == "handeye":
        return HandEyeProcedure(
            board(),
            settings.camera,
            arm,
            mount=settings.mount,
            image=settings.image,
            max_joint_speed_rad_s=settings.max_joint_speed_rad_s,
        )
    rgb_T_depth = None
    if settings.registration:
        reg = read_calibration(path(settings.registration), "registration")
        rgb_T_depth = reg.get("rgb_T_depth")
    import numpy as np

    return CameraRobotProcedure(
        settings.camera,
        arm,
        settings.marker_radius_m,
        rgb_T_depth=None if rgb_T_depth is None else np.asarray(rgb_T_depth, dtype=float),
        threshold_m=settings.threshold_m,
        max_joint_speed_rad_s=settings.max_joint_speed_rad_s,
    )


class CalibrationCore:
    """Collects samples from stream messages, solves when enough, writes the file.

    Args:
        settings: What to calibrate.
        procedure: The procedure core (from :func:`build_procedure`).
        out: The calibration file.
    """

    def __init__(self, settings: CalibrationSettings, procedure: Procedure, out: Path) -> None:
        self.settings = settings
        self.procedure = procedure
        self.out = out
        self.every_ns = int(settings.every_s * 1e9)
        self._bucket: dict[str, int] = {}
        self._taken: dict[str, set[int]] = {}
        self._next_try = settings.samples
        self.solution: Solution | None = None
        self.error = ""

    @property
    def done(self) -> bool:
        """The calibration file has been written."""
        return self.solution is not None

    def progress(self) -> str:
        """One line for the heartbeat."""
        if self.solution is not None:
            return f"done: wrote {self.out}"
        detail = f"{self.procedure.samples()}/{self.settings.samples} samples"
        return f"{detail}; last try: {self.error}" if self.error else detail

    def step(self, stream: str, msg: Message) -> Solution | None:
        """Feed one message; the solution when this message completed the calibration.

        Raises:
            CalibrationError: Input that makes the procedure meaningless (image sizes
                that disagree with their camera_info, joint states without the robot's joints).
        """
        if self.done:
            return None
        if isinstance(msg, RawImage):
            taken = self._taken.setdefault(stream, set())
            if msg.stamp_ns in taken:
                return None  # the same frame again (a replay loop): not a new view
            if self.every_ns:
                bucket = msg.stamp_ns // self.every_ns
                if self._bucket.get(stream) == bucket:
                    return None  # one image per stream and interval
                self._bucket[stream] = bucket
            taken.add(msg.stamp_ns)
        self.procedure.add(stream, msg)
        if self.procedure.samples() < self._next_try:
            return None
        try:
            solution = self.procedure.solve()
        except CalibrationError as exc:
            self.error = exc.problem
            self._next_try = self.procedure.samples() + max(1, self.settings.samples // 4)
            return None
        source = {"online": "bus", "procedure": self.settings.procedure}
        source |= {"camera": self.settings.camera, "samples": str(self.procedure.samples())}
        write_calibration(self.out, solution.kind, solution.result, source)
        self.solution = solution
        return solution


class CalibrationNode(Node):
    """Subscribes to the procedure's streams, feeds the core, writes the calibration file.

    Joint states bypass the inbox (which keeps only the freshest few per key, right
    for images): every one is needed to know where the robot was and whether it was
    still, so the bus callback only appends them to a deque the node thread drains.
    """

    tick_period_s = 0.2

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        super().__init__(ctx, bus)
        settings: CalibrationSettings = ctx.settings
        procedure = build_procedure(settings, ctx.config_dir)
        self.core = CalibrationCore(settings, procedure, ctx.resolve(settings.out))
        self._prefix = bus.key("")
        self._joints: deque[JointState] = deque()
        self.failure = ""

    def inputs(self) -> dict[str, type[Message]]:
        streams = self.core.procedure.inputs().items()
        return {self.bus.key(s): t for s, t in streams if t is not JointState}

    def run(self, stop: threading.Event) -> None:
        streams = self.core.procedure.inputs()
        sub = None
        if "robot/joint_state" in streams:
            sub = self.bus.subscribe(
                self.bus.key("robot/joint_state"), JointState, lambda _k, m: self._joints.append(m)
            )
        try:
            super().run(stop)
        finally:
            if sub is not None:
                sub.close()

    def on_tick(self, now_ns: int) -> Outputs:
        self._feed("", None)
        return ()

    def on_message(self, key: str, msg: Message) -> Outputs:
        self._feed(key, msg)
        return ()

    def _feed(self, key: str, msg: Message | None) -> None:
        if self.failure:
            self._joints.clear()  # collecting has stopped: keeping them would grow forever
            return
        try:
            while self._joints:
                self.core.step("robot/joint_state", self._joints.popleft())
            if isinstance(msg, JointState):  # fed directly (tests)
                self.core.step("robot/joint_state", msg)
                return
            if msg is None:
                return
            solution = self.core.step(key.removeprefix(self._prefix), msg)
        except CalibrationError as exc:
            self.failure = exc.problem  # bad input for good: say so, stop collecting
            self.log.error("calibration cannot proceed: %s", exc.problem)
            return
        if solution is not None:
            for line in solution.report:
                self.log.info("%s", line)
            self.log.info("wrote %s", self.core.out)
        return

    def status(self) -> tuple[str, str]:
        if self.failure:
            return "degraded", self.failure
        return "ok", self.core.progress()
