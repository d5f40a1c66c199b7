"""[HRI-3D] Fig. 8's wrong depths, ridden through: camera 0's whole depth image reads
wrong (4 m: the IR not reflected, the background seen; or 0.6 m: something in front)
for 1, 3, 10 or 30 frames while the arm moves, with and without the other camera.

The referee is what the cell has: the encoders (the robot's joint states) and the
other camera. Each burst run is compared with the same frames without the burst
(the control): the burst may only cost the estimate what predicting costs, so its
deviation from the control stays within 3 of its own sigmas while a point is
reported (a point lost has no estimate), and once good data returns the estimate is
back within 5 mm of the truth. Without any referee (one camera, the encoders not
refereeing) a burst is ridden through for ``adopt_after_s`` and no longer
(kinematics.kalman_kernels)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from numpy.typing import NDArray

from configs import CONFIGS_DIR
from kinematics import ThreePointPose
from perception.arm_tracker.core import ArmTrackerCore, ArmTrackerSettings
from sensors.camera_frames import depth_m, rgb_pixels
from services.arm_tracker.cameras import tracker_camera
from tools.bench.arm_tracker_evaluate import collect_streams, sim_with_cameras

Array = NDArray[np.float64]
VIEWS = (((1.3, 0.9, 1.3), (0.35, 0.0, 0.35)), ((1.2, -0.6, 1.3), (0.45, 0.0, 0.2)))
LENGTHS = (1, 3, 10, 30)
#: Frames after the burst in which the estimate must be back within 5 mm.
SETTLE = 3


@dataclass
class _Cell:
    effects: str
    sim: object
    cams: list[object]
    stamps: list[int]
    images: dict[int, dict[str, tuple[NDArray[np.uint8], Array]]]
    truth: dict[int, Array]
    encoders: list[tuple[int, Array]]
    start: int
    seen_by_cam1: list[NDArray[np.bool_]]


@dataclass
class _Run:
    points: list[Array]
    covariances: list[Array]
    tool_m: list[Array | None]
    lost: list[NDArray[np.bool_]]
    adoptions: list[NDArray[np.int64]]
    rejected: int
    reacquired: int


def _track(
    cell: _Cell,
    names: tuple[str, ...],
    length: int = 0,
    wrong_m: float = 4.0,
    referee: bool = True,
) -> _Run:
    cams = [c for c in cell.cams if c.name in names]  # type: ignore[attr-defined]
    core = ArmTrackerCore(
        cell.sim.arm,  # type: ignore[attr-defined]
        [tracker_camera(c) for c in cams],  # type: ignore[arg-type]
        np.asarray(cell.sim.settings.q_home_rad),  # type: ignore[attr-defined]
        ArmTrackerSettings(encoder_referee=referee),
    )
    out = _Run([], [], [], [], [], 0, 0)
    e = 0
    for i, stamp in enumerate(cell.stamps):
        while e < len(cell.encoders) and cell.encoders[e][0] <= stamp + 8_000_000:
            core.joint_state(*cell.encoders[e])
            e += 1
        for name in names:
            rgb, depth = cell.images[stamp][name]
            if name == "cam0" and cell.start <= i < cell.start + length:
                depth = np.full_like(depth, wrong_m)
            core.step(name, stamp, rgb, depth)
        out.points.append(core.bank.positions.copy())
        out.covariances.append(core.bank.position_covariances.copy())
        out.lost.append(core.bank.lost().copy())
        out.adoptions.append(core.bank.reacquired.copy())
        tool = None if out.lost[-1].any() else core.pose_from_points.tool_pose(out.points[-1])
        out.tool_m.append(None if tool is None else tool[:3, 3])
    out.rejected, out.reacquired = int(core.bank.rejected.sum()), int(core.bank.reacquired.sum())
    return out


@pytest.fixture(scope="module", params=["ideal", "realistic"])
def cell(request: pytest.FixtureRequest) -> _Cell:
    """The pick-and-place cycle seen by two cameras with exact depth (``ideal``: the
    5 mm is the burst's trace alone) or Kinect v1's noise, dropouts and flying pixels
    (``realistic``: one camera alone is several mm off the truth with no burst at all)."""
    sim, cams = sim_with_cameras(CONFIGS_DIR, VIEWS, effects=request.param)
    frames, encoders = collect_streams(sim, 5.0)
    stamps = [s for s in sorted(frames) if "sim/truth/markers" in frames[s]]
    images = {
        s: {
            c.name: (
                rgb_pixels(frames[s][f"camera/{c.name}/rgb"]),  # type: ignore[arg-type]
                depth_m(frames[s][f"camera/{c.name}/depth"]),  # type: ignore[arg-type]
            )
            for c in cams
        }
        for s in stamps
    }
    truth = {s: np.array(frames[s]["sim/truth/markers"].positions_m) for s in stamps}  # type: ignore[attr-defined]
    seen = {}
    for cam in cams:
        # Never stepped, so every frame is searched whole: what the camera sees in it.
        looker = ArmTrackerCore(sim.arm, [tracker_camera(cam)], np.asarray(sim.settings.q_home_rad))
        seen[cam.name] = [looker.measure(cam.name, *images[s][cam.name]).valid for s in stamps]
    # The burst starts where cam0 sees every marker for its whole length and the
    # settling after it, while the arm moves; cam1 sees what it sees there (a marker
    # hidden from it by the arm has only cam0 and the encoders).
    lead = 6  # frames of it before the burst, for the filters to settle
    need = lead + max(LENGTHS) + SETTLE + 3
    for i in range(30, len(stamps) - need):
        if all(v.all() for v in seen["cam0"][i : i + need]):
            return _Cell(
                request.param,
                sim,
                list(cams),
                stamps,
                images,
                truth,
                encoders,
                i + lead,
                seen["cam1"],
            )
    pytest.fail("no stretch where cam0 sees all three markers")


@pytest.fixture(scope="module")
def controls(cell: _Cell) -> dict[tuple[tuple[str, ...], bool], _Run]:
    return {
        (names, referee): _track(cell, names, referee=referee)
        for names in (("cam0", "cam1"), ("cam0",))
        for referee in (True, False)
    }


def _worst_sigma(
    run: _Run, control: _Run, frames: range, which: NDArray[np.bool_] | None = None
) -> float:
    """The largest deviation of a reported point (of ``which``) from the control, in
    its own sigma along the deviation."""
    worst = 0.0
    for i in frames:
        for k in np.flatnonzero(~run.lost[i] & (True if which is None else which)):
            dev = run.points[i][k] - control.points[i][k]
            size = float(np.linalg.norm(dev))
            if size > 0:
                u = dev / size
                worst = max(worst, size / float(np.sqrt(u @ run.covariances[i][k] @ u)))
    return worst


def _taken_during(cell: _Cell, run: _Run, length: int) -> NDArray[np.int64]:
    """Per point, the candidates adopted while the burst lasted (its wrong readings)."""
    taken: NDArray[np.int64] = (
        run.adoptions[cell.start + length - 1] - run.adoptions[cell.start - 1]
    )
    return taken


def _tool_error_mm(cell: _Cell, run: _Run, i: int) -> float:
    """The tool position's error against the truth's, mm (inf while a point is lost)."""
    tool = run.tool_m[i]
    if tool is None:
        return float("inf")
    assert cell.sim.arm.config.markers is not None  # type: ignore[attr-defined]
    truth = ThreePointPose(cell.sim.arm.config.markers).tool_pose(cell.truth[cell.stamps[i]])  # type: ignore[attr-defined]
    return float(np.linalg.norm(tool - truth[:3, 3]) * 1e3)


def _error_mm(cell: _Cell, run: _Run, i: int, which: NDArray[np.bool_] | None = None) -> float:
    """The largest error of the points (of ``which``) against the truth, mm."""
    err = np.linalg.norm(run.points[i] - cell.truth[cell.stamps[i]], axis=1)
    return float(err[True if which is None else which].max() * 1e3)


@pytest.mark.parametrize("wrong_m", [4.0, 0.6])
@pytest.mark.parametrize("other_camera", [True, False], ids=["with-cam1", "cam0-alone"])
@pytest.mark.parametrize("length", LENGTHS)
def test_a_burst_of_wrong_depth_is_ridden_through(
    cell: _Cell,
    controls: dict[tuple[tuple[str, ...], bool], _Run],
    length: int,
    other_camera: bool,
    wrong_m: float,
) -> None:
    names = ("cam0", "cam1") if other_camera else ("cam0",)
    control = controls[(names, True)]
    run = _track(cell, names, length, wrong_m)
    back = cell.start + length
    sigma = _worst_sigma(run, control, range(cell.start, back + SETTLE + 1))
    error = max(_error_mm(cell, run, i) for i in range(back + SETTLE, back + SETTLE + 3))
    ctrl_error = max(_error_mm(cell, control, i) for i in range(back + SETTLE, back + SETTLE + 3))
    lost = sum(bool(run.lost[i].any()) for i in range(cell.start, back + SETTLE))
    tool = max(_tool_error_mm(cell, run, i) for i in range(back + SETTLE, back + SETTLE + 3))
    ctrl_tool = max(
        _tool_error_mm(cell, control, i) for i in range(back + SETTLE, back + SETTLE + 3)
    )
    print(
        f"burst {length} frames at {wrong_m} m, {'+'.join(names)}: worst {sigma:.2f} sigma "
        f"from the control, {error:.1f} mm from the truth {SETTLE} frames after "
        f"(control {ctrl_error:.1f} mm), the tool {tool:.1f} mm (control {ctrl_tool:.1f} mm), "
        f"{lost} frames with a point lost, "
        f"{run.rejected - control.rejected} more rejections, {run.reacquired} adoptions"
    )
    assert _taken_during(cell, run, length).sum() == 0  # the wrong depths never taken
    assert run.reacquired == control.reacquired
    assert run.rejected - control.rejected >= 3 * length  # each wrong reading refused
    assert sigma <= 3.0
    _assert_back(cell, tool, ctrl_tool)
    assert error <= ctrl_error + 0.5  # every marker where it is without the burst


def _assert_back(cell: _Cell, error_mm: float, control_mm: float) -> None:
    """The tool back within 5 mm of the truth: exactly with exact depth; with Kinect
    noise, or where the tracker is without the burst (one camera alone can be further
    off than that with no burst at all)."""
    if cell.effects == "ideal":
        assert error_mm <= 5.0
    else:
        assert error_mm <= max(5.0, control_mm + 0.5)


@pytest.mark.parametrize("length", LENGTHS)
def test_without_the_encoders_the_other_camera_referees(
    cell: _Cell, controls: dict[tuple[tuple[str, ...], bool], _Run], length: int
) -> None:
    """The points cam1 sees through the burst ride through it however long; a point
    it does not see has no referee, and rides through bursts shorter than
    ``adopt_after_s``."""
    names = ("cam0", "cam1")
    control = controls[(names, False)]
    run = _track(cell, names, length, referee=False)
    back = cell.start + length
    refereed = np.all(cell.seen_by_cam1[cell.start : back], axis=0)
    short = length / 30 < ArmTrackerSettings().adopt_after_s
    judged = refereed | short
    frames = range(cell.start, back + SETTLE + 1)
    sigma = _worst_sigma(run, control, frames, judged)
    after = range(back + SETTLE, back + SETTLE + 3)
    error = max(_error_mm(cell, run, i, judged) for i in after)
    ctrl_error = max(_error_mm(cell, control, i, judged) for i in after)
    print(
        f"burst {length}, cameras only, markers {np.flatnonzero(refereed).tolist()} seen "
        f"by cam1 throughout: {sigma:.2f} sigma, {error:.1f} mm after (control {ctrl_error:.1f})"
    )
    assert refereed.any()  # something is judged by the other camera
    assert not _taken_during(cell, run, length)[judged].any()
    assert sigma <= 3.0
    assert error <= ctrl_error + 0.5


def test_with_no_referee_at_all_a_burst_is_ridden_through_for_adopt_after_s(
    cell: _Cell, controls: dict[tuple[tuple[str, ...], bool], _Run]
) -> None:
    """One camera, the encoders not refereeing: nothing tells the wrong readings from
    a target that moved but their agreement over time. Bursts shorter than
    ``adopt_after_s`` (0.6 s, 18 frames) are ridden through; a longer one is taken
    then, after its point has been reported lost (``lost_after_s``, 0.5 s): the pose
    stops before it jumps."""
    control = controls[(("cam0",), False)]
    for length in (1, 3, 10, 17):
        run = _track(cell, ("cam0",), length, referee=False)
        back = cell.start + length
        assert not _taken_during(cell, run, length).any(), length
        assert _worst_sigma(run, control, range(cell.start, back + SETTLE + 1)) <= 3.0
    run = _track(cell, ("cam0",), 30, referee=False)
    before = run.adoptions[cell.start - 1]
    adopted_at = next(
        i for i in range(cell.start, len(cell.stamps)) if (run.adoptions[i] > before).any()
    )
    frames_s = (cell.stamps[adopted_at] - cell.stamps[cell.start]) / 1e9
    print(f"burst 30, no referee: the wrong depth taken after {frames_s:.3f} s")
    assert frames_s >= ArmTrackerSettings().adopt_after_s
    assert run.lost[adopted_at - 1].any()  # lost (no pose reported) before it was taken
    assert _error_mm(cell, run, adopted_at) > 1000  # and then it is the wrong depth
