"""The cell simulator engine: robot controller, people, cameras, ground truth.

``CellSim.advance(until_ns)`` steps the physics at the joint-state rate, renders
camera frames when they are due, and returns every message whose publication
time has come (sensor latency and jitter delay them; drops remove them). Time
is given by the caller, so the same engine runs in real time on the bus and
faster than real time in tests (:func:`run`). One seed makes a run repeatable.
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from bus.messages import DriverCommand, Message
from kinematics import ArmCapsules, ArmModel, ClosedFormIK, load_robot_config
from kinematics.body import body_capsules
from kinematics.transforms import apply_transform, invert_transform
from sensors.camera_frames import frame_messages
from sensors.kinect_recordings import load_skeleton_recording
from sim.aruco_plate import PlateArtist
from sim.controller import Move, RobotController
from sim.depth_effects import NoisePool, measured_depth_mm
from sim.joint_torques import JointTorques
from sim.outputs import SimOutput, robot_messages, truth_messages
from sim.people import PersonPlayer, Walk
from sim.pick_and_place import TableParts, pick_and_place_moves
from sim.scene import (
    ARM_ID_BASE,
    MARKER_ID_BASE,
    OCCLUDER_ID,
    PART_ID_BASE,
    PERSON_ID_BASE,
    PLATE_ID,
    SimSettings,
    capsule_solid,
    sphere_solid,
    static_solids,
)
from sim.sim_camera import SimCamera

__all__ = ["CellSim"]

Array = NDArray[np.float64]


class CellSim:
    """The simulated cell.

    Args:
        settings: The cell's description.
        config_dir: Folder relative paths (robot file, recordings) resolve against.
        start_ns: Simulation start time (the controller's clock), ns.
        render_frames: False steps the robot and the world at the same instants (joint
            states and every camera's frame times) but renders and publishes no camera
            frame and no ``sim/truth/*`` of frames: the diagnosis re-simulates a
            recording this way, rendering only the frames it compares (:meth:`moving_solids`).
        script_started: False holds the scenario (people, scripted gestures, occlusions
            and camera faults) at its time 0 until :meth:`start_script`; the robot
            and the cameras run meanwhile (a cell that is still starting sees the
            scenario's first instant, not a person who walked past unseen).
        render_thread: Render frames on a thread of their own (the real-time node):
            the world at a frame's instant is taken at once, and the joint states go
            on at their rate while it is drawn, as a camera and a controller are two
            devices (the compiled kernels release the interpreter). At most one frame
            waits behind the one drawn; later ones are skipped (``frames_skipped``).
            Off, :meth:`advance` draws each frame before it returns (repeatable runs).
            Either way the same seed gives the same images. Call :meth:`close`.
    """

    def __init__(
        self,
        settings: SimSettings,
        config_dir: Path,
        start_ns: int = 0,
        render_frames: bool = True,
        script_started: bool = True,
        render_thread: bool = False,
    ) -> None:
        self.settings = settings
        self.render_frames = render_frames
        self.rng = np.random.default_rng(settings.seed)
        self.arm = ArmModel.from_config(load_robot_config(config_dir / settings.robot))
        self.ik = ClosedFormIK(self.arm.config)
        self.capsules = ArmCapsules(self.arm)
        plate = self.arm.config.aruco_plate
        self.plate: PlateArtist | None = None
        if "aruco_plate" in settings.tool_targets:
            if plate is None:
                raise ValueError(f"tool_targets: {settings.robot} has no [aruco_plate]")
            self.plate = PlateArtist(plate, PLATE_ID, 11)
        self._base_T_plate: Array | None = None
        self.joint_names = tuple(j.name for j in self.arm.config.joints)
        q0 = np.asarray(settings.q_home_rad, dtype=float)
        if len(q0) != self.arm.dof:
            raise ValueError(
                f"q_home_rad has {len(q0)} values, the robot has {self.arm.dof} joints"
            )
        model, data = self.arm.model, self.arm.model.createData()
        self.controller = RobotController(
            q0=q0,
            vmax=self.arm.config.velocity_limits(),
            amax=np.array([j.acceleration_rad_s2 for j in self.arm.config.joints]),
            settings=settings.controller,
            effects=settings.robot_effects,
            gravity_torque=lambda q: pin.computeGeneralizedGravity(model, data, q),
        )
        self.torques = JointTorques(self.arm, settings.robot_effects)
        self.static = static_solids(settings)
        self.table = TableParts(settings.parts)
        self.people = [
            (
                spec,
                PersonPlayer(
                    Walk(
                        spec.start_xy_m, spec.end_xy_m, spec.speed_m_s, spec.pause_s, spec.start_s
                    ),
                    load_skeleton_recording(config_dir / spec.recording)
                    if spec.recording
                    else None,
                ),
            )
            for spec in settings.people
        ]
        self.cameras = [
            SimCamera.make(
                c,
                self.static,
                start_ns,
                np.random.default_rng([settings.seed, 1 + i]),
                render=render_frames,
            )
            for i, c in enumerate(settings.cameras)
        ]
        pixels = max((c.depth.width * c.depth.height for c in settings.cameras), default=0)
        self.noise_pool = (
            NoisePool(self.rng, pixels)
            if any(c.depth_effects().noise for c in settings.cameras)
            else None
        )
        self.now_ns = start_ns
        self.start_ns = start_ns
        #: When the scenario's time 0 is (None: held at 0, not started yet), ns.
        self.script_start_ns: int | None = start_ns if script_started else None
        self._js_period_ns = int(1e9 / settings.joint_state_rate_hz)
        self._next_js_ns = start_ns
        self._pending: list[SimOutput] = []
        self._seq = itertools.count()
        self._lock = threading.Lock()  # _pending, _in_flight: shared with the render thread
        self._renderer = (
            ThreadPoolExecutor(max_workers=1, thread_name_prefix="sim-render")
            if render_thread
            else None
        )
        self._in_flight = 0
        self._render_error: BaseException | None = None
        self._truth_ns: int | None = None  # the last instant ground truth was given for
        self.render_s = 0.0
        self.frames_rendered = 0
        self.frames_skipped = 0
        self.cycle_moves: list[Move] = (
            pick_and_place_moves(self.ik, settings)
            if settings.cycle and settings.command_source == "cycle"
            else []
        )
        self._cycle_index = 0
        self._last_tag = ""

    # --- inputs -----------------------------------------------------------------------
    def set_override(
        self, scale: float, stop: bool, stamp_ns: int, received_ns: int | None = None
    ) -> None:
        """Feed the safety supervisor's override to the controller (received at
        ``received_ns``, the simulation's clock; default: its last step)."""
        self.controller.set_override(scale, stop, stamp_ns, received_ns)

    def command(self, cmd: DriverCommand) -> None:
        """A command for the controller (``command_source = "bus"``: the software robot's
        ``robot/driver/command``): queue a move, pause, resume or cancel.

        Raises:
            ValueError: A move whose goal does not have one angle per joint.
        """
        c = self.controller
        if cmd.action != "move":
            {"pause": c.pause, "resume": c.resume}.get(cmd.action, c.cancel)()
            return
        if len(cmd.goal_rad) != self.arm.dof:
            raise ValueError(
                f"goal_rad has {len(cmd.goal_rad)} values, the robot has {self.arm.dof} joints"
            )
        goal = np.asarray(cmd.goal_rad, dtype=float)
        c.command(Move(goal, cmd.speed_fraction, cmd.tag, request_id=cmd.request_id))

    # --- stepping ---------------------------------------------------------------------
    def _emit(self, publish_ns: int, stream: str, msg: Message) -> None:
        with self._lock:
            heapq.heappush(self._pending, SimOutput(publish_ns, next(self._seq), stream, msg))

    def __getstate__(self) -> dict[str, object]:
        # A copy (the diagnosis forks a simulation to try a change) draws in line.
        with self._lock:
            state = self.__dict__.copy()
        del state["_lock"]
        state["_renderer"], state["_in_flight"] = None, 0
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    def close(self) -> None:
        """Stop the render thread (the frame it draws is finished, queued ones are not)."""
        if self._renderer is not None:
            self._renderer.shutdown(wait=True, cancel_futures=True)

    def _step_robot(self, t_ns: int, publish: bool = True) -> None:
        """Advance the robot to ``t_ns``; publish its joint state and status if asked."""
        c = self.controller
        if c.idle and (nxt := self.next_cycle_move) is not None:
            c.command(nxt)
            self._cycle_index += 1
            if self._cycle_index % len(self.cycle_moves) == 0:
                self.table.reset()
        state = c.step(t_ns)
        if state.tag != self._last_tag:
            self._on_task_change(self._last_tag)
            self._last_tag = state.tag
        if not publish:
            return
        effort = self.torques.at(t_ns, state.q_link, state.qd_cmd)
        for stream, msg in robot_messages(t_ns, self.joint_names, state, len(c.queue), effort):
            self._emit(t_ns, stream, msg)

    def _on_task_change(self, finished: str) -> None:
        self.table.task_done(finished, self.arm.fk(self.controller.link_angles()))

    def _dynamic_solids(self, t_s: float) -> tuple[Array, dict[int, tuple[Array, Array]]]:
        q = self.controller.link_angles()
        caps = self.capsules.at(q)
        rows = [
            capsule_solid(ARM_ID_BASE + i, 3, caps.p0[i], caps.p1[i], float(caps.radius[i]))
            for i in range(len(caps))
        ]
        tool = self.arm.fk(q)
        self.table.carry(tool)
        if "colour_markers" in self.settings.tool_targets:
            for i, p in enumerate(self.marker_positions(tool)):
                rows.append(sphere_solid(MARKER_ID_BASE + i, 6 + i, p, self.marker_radius_m))
        if self.plate is not None:
            row, self._base_T_plate = self.plate.solid(tool)
            rows.append(row)
        rows += self.table.solids(PART_ID_BASE)
        skeletons: dict[int, tuple[Array, Array]] = {}
        for k, (person, player) in enumerate(self.people):
            joints = player.posed(t_s, person.track_id, self.settings.gestures)
            for j, (_, a, b, r) in enumerate(body_capsules(joints)):
                rows.append(capsule_solid(PERSON_ID_BASE + 100 * k + j, 4, a, b, r))
            skeletons[person.track_id] = (
                np.array(list(joints.keys())),
                np.array(list(joints.values())),
            )
        return np.stack(rows), skeletons

    def start_script(self, t_ns: int) -> None:
        """Start the scenario's clock at ``t_ns`` (if it was held); later calls do nothing."""
        if self.script_start_ns is None:
            self.script_start_ns = t_ns

    def scenario_s(self, t_ns: int) -> float:
        """The scenario's time at ``t_ns``, seconds (0 while it is held)."""
        start = self.script_start_ns
        return 0.0 if start is None else max(0.0, (t_ns - start) / 1e9)

    def step_to(self, t_ns: int) -> None:
        """Step the robot and the world to ``t_ns`` without publishing, as a camera
        frame at ``t_ns`` does: a re-simulation steps at the instants the recorded run
        stepped (its frames, some skipped in real time), so the controller integrates
        over the same steps. Times before the last step are ignored."""
        last = self.controller.last_ns
        if last is None or t_ns > last:
            self._step_robot(t_ns, publish=False)
            self.now_ns = max(self.now_ns, t_ns)

    def moving_solids(self) -> tuple[Array, dict[int, tuple[Array, Array]]]:
        """The solids that move (the arm, its markers or plate, the parts, the people)
        as the world is at :attr:`now_ns`, and each person's skeleton (track id ->
        joint names, positions); :attr:`static` holds the rest of the room."""
        return self._dynamic_solids(self.scenario_s(self.now_ns))

    @property
    def marker_radius_m(self) -> float:
        """The markers' radius (the robot config's), metres."""
        m = self.arm.config.markers
        return m.radius_m if m is not None else 0.0

    def marker_positions(self, base_T_tool: Array) -> Array:
        """The three markers' true positions in the base frame, (3, 3)."""
        m = self.arm.config.markers
        local = np.zeros((0, 3)) if m is None else np.array([m.p1_m, m.p2_m, m.p3_m])
        return apply_transform(base_T_tool, local) if len(local) else local

    def _render_frame(
        self, cam: SimCamera, t_ns: int, moving: tuple[Array, dict[int, tuple[Array, Array]]]
    ) -> None:
        """Render and queue one frame of ``cam`` at ``t_ns``; ``moving`` is
        :meth:`_dynamic_solids` at that instant (shared by the cameras due then)."""
        spec = cam.spec
        timing = spec.timing
        t_s = self.scenario_s(t_ns)
        solids, skeletons = moving
        if spec.occluded_at(t_s):
            # A hand over the lens: a sphere wider than the view, its surface 0.1 m away.
            centre = apply_transform(invert_transform(cam.depth_T_base), np.array([0, 0, 0.3]))
            hand = sphere_solid(OCCLUDER_ID, 4, centre, 0.2)
            solids = np.vstack([solids, hand[None, :]])
        if not self.render_frames:
            return  # the world has moved to t_ns; nothing is rendered or published
        stamp = int(
            t_ns
            + timing.clock_offset_s * 1e9
            + (t_ns - self.start_ns) * timing.clock_drift_ppm * 1e-6
            + timing.stamp_shift_ns(t_s)
        )
        stamp = max(stamp, 0)
        delay = (
            timing.latency_s + abs(self.rng.normal(0.0, timing.jitter_s))
            if timing.jitter_s
            else timing.latency_s
        )
        publish = t_ns + int(delay * 1e9)
        dropped = timing.drop_prob > 0 and self.rng.random() < timing.drop_prob
        dropped = dropped or timing.blackout_at(t_s)
        colour = spec.render_rgb and cam.frame % spec.rgb_every == 0
        every = max(1, round(spec.fps * spec.points_period_s))
        points = spec.points_period_s > 0 and cam.frame % every == 0
        base_T_plate = None if self._base_T_plate is None else self._base_T_plate.copy()
        frame = (cam, t_s, stamp, publish, dropped, colour, points, solids, base_T_plate)
        if self._renderer is None:
            self._draw_frame(*frame)
        else:
            with self._lock:
                if self._in_flight >= 2:  # one drawn, one waiting: a camera does not queue
                    self.frames_skipped += 1
                    return
                self._in_flight += 1
            self._renderer.submit(self._draw_frame, *frame).add_done_callback(self._drawn)
        # Ground truth at the true exposure time, once per instant some camera exposes
        # (cameras out of phase each get theirs: a tracker is judged at its frames).
        if t_ns != self._truth_ns:
            self._truth_ns = t_ns
            markers = self.marker_positions(self.arm.fk(self.controller.link_angles()))
            for stream, msg in truth_messages(t_ns, markers, skeletons, self.table.centres_m):
                self._emit(t_ns, stream, msg)

    def _draw_frame(
        self,
        cam: SimCamera,
        t_s: float,
        stamp: int,
        publish: int,
        dropped: bool,
        colour: bool,
        points: bool,
        solids: Array,
        base_T_plate: Array | None,
    ) -> None:
        """Draw one frame of the world as it was taken, and queue its messages."""
        spec = cam.spec
        t0 = time.perf_counter()
        buf = cam.depth_rc.render(
            solids, cam.depth_T_base, onto=cam.static_depth.copy_into(cam.scratch_depth)
        )
        self.render_s += time.perf_counter() - t0
        self.frames_rendered += 1
        depth = measured_depth_mm(buf, spec.depth_effects(), cam.rng, self.noise_pool)
        if spec.timing.frozen_at(t_s) and cam.last_depth_mm is not None:
            depth = cam.last_depth_mm
        if dropped:
            return
        cam.last_depth_mm = depth
        rgb = cam.draw_rgb(solids, self.plate, base_T_plate) if colour else None
        for stream, msg in frame_messages(
            spec.name,
            stamp,
            depth,
            spec.depth,
            rgb,
            spec.rgb,
            points_stride_px=spec.points_stride_px if points else None,
        ):
            self._emit(publish, stream, msg)

    def _drawn(self, done: Future[None]) -> None:
        with self._lock:
            self._in_flight -= 1
            if done.exception() is not None and self._render_error is None:
                self._render_error = done.exception()

    def next_due_ns(self) -> int:
        """When :meth:`advance` next has work: the next joint-state sample or camera
        frame, or the publication of the next pending message (cell time, ns)."""
        due = self._next_js_ns
        for cam in self.cameras:
            due = min(due, cam.next_frame_ns)
        with self._lock:
            if self._pending:
                due = min(due, self._pending[0].publish_ns)
        return due

    @property
    def next_cycle_move(self) -> Move | None:
        """The move the cycle commands next (None: it does not cycle)."""
        moves = self.cycle_moves
        return moves[self._cycle_index % len(moves)] if moves else None

    def advance(self, until_ns: int, max_frame_lag_ns: int | None = None) -> list[SimOutput]:
        """Simulate up to ``until_ns``; return the messages due by then, in publication order.

        Args:
            until_ns: Cell time to reach.
            max_frame_lag_ns: In real time, camera frames due more than this long ago
                are skipped (counted in ``frames_skipped``) rather than rendered late:
                a real camera does not queue its past.
        """
        if max_frame_lag_ns is not None:
            for cam in self.cameras:
                while cam.next_frame_ns < until_ns - max_frame_lag_ns:
                    cam.frame += 1
                    cam.next_frame_ns = cam.frame_ns(self.start_ns)
                    self.frames_skipped += 1
        while True:
            next_frame = min((c.next_frame_ns for c in self.cameras), default=None)
            t = self._next_js_ns if next_frame is None else min(self._next_js_ns, next_frame)
            if t > until_ns:
                break
            if t == self._next_js_ns:
                self._step_robot(t)
                self._next_js_ns += self._js_period_ns
            if t != self.controller.last_ns:
                # The world moves between joint-state samples: a frame sees it at its time.
                self._step_robot(t, publish=False)
            moving = None  # the world at t, placed once for every camera whose frame is due
            for cam in self.cameras:
                if cam.next_frame_ns == t:
                    if moving is None:
                        moving = self._dynamic_solids(self.scenario_s(t))
                    self._render_frame(cam, t, moving)
                    cam.frame += 1
                    cam.next_frame_ns = cam.frame_ns(self.start_ns)
            self.now_ns = t
        out = []
        with self._lock:
            if self._render_error is not None:
                raise self._render_error
            while self._pending and self._pending[0].publish_ns <= until_ns:
                out.append(heapq.heappop(self._pending))
        return out
