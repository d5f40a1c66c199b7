"""Re-simulating a recording with the cell's simulator, for the MCAP mode.

The cell config's ``[services.sim]`` (the first service of kind ``sim``) is the
model under test: the robot, its controller and modelled effects, the cameras,
the room, the people. :func:`resimulate` runs :class:`sim.engine.CellSim` on the
recorded inputs: the speed overrides of its ``override_stream`` and, with
``command_source = "bus"``, the driver commands, each applied where the
recorder received it (``log_time``), as the simulator node applies them. The
simulator steps at the joint-state and every camera's frame instants whether or
not it renders (``render_frames=False``), so the controller integrates over the
same steps as the run that was recorded.

Time origin: a simulation starts its pick-and-place cycle at its start time, and a
recorder may have missed the first messages. :func:`find_origin` assumes the
first recorded joint state is the start, checks it against the recorded
``robot/status`` tasks (which follow the commanded trajectory, not the arm, so no
servo or sensor effect moves them), and otherwise searches the origins where the
task transitions line up, on the joint-state period's lattice. Without a status
stream the first joint state is taken as the start (with a warning).
"""

from __future__ import annotations

import copy
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.messages import JointState, RobotStatus
from diagnosis.recording import PointSeries, RecordedStreams, Series
from sim.controller import ControllerSettings
from sim.engine import CellSim
from sim.scene import SimSettings

__all__ = [
    "JointRunner",
    "Origin",
    "Resim",
    "fast_joints",
    "find_origin",
    "resimulate",
]

Array = NDArray[np.float64]
_PREFIX_S = 10.0  # how much of the run an origin candidate is checked on


@dataclass
class Resim:
    """The expected streams.

    Attributes:
        joints: The simulator's ``robot/joint_state`` (what the encoders report).
        truth_joints: Its ``sim/truth/joint_state`` (link angles).
        probe_t_ns: Instants asked for (recorded marker, tool, skeleton, frame stamps).
        probe_link: Link angles at the probes (the state after the last step <= probe).
        probe_skeletons: Skeleton joints at the probes (``track/joint`` names).
        moving: Camera frame stamp -> the moving solids at that instant.
        status: ``(stamp_ns, task)`` of the simulator's ``robot/status``.
    """

    joints: Series
    truth_joints: Series
    probe_t_ns: NDArray[np.int64]
    probe_link: Array
    probe_skeletons: PointSeries | None
    moving: dict[int, Array] = field(default_factory=dict)
    status: list[tuple[int, str]] = field(default_factory=list)


def _inputs(settings: SimSettings, rec: RecordedStreams) -> list[tuple[int, int, object]]:
    """(time, order, message) of what drives the simulator, in order."""
    events: list[tuple[int, int, object]] = []
    for key, items in rec.overrides.items():
        if key == settings.override_stream:
            events += [(t, 0, m) for t, m in items]
    if settings.command_source == "bus":
        events += [(t, 1, m) for t, m in rec.commands]
    events.sort(key=lambda e: (e[0], e[1]))
    return events


def resimulate(
    settings: SimSettings,
    config_dir: Path,
    rec: RecordedStreams,
    origin_ns: int,
    end_ns: int,
    probes_ns: list[int] | None = None,
    frame_stamps_ns: list[int] | None = None,
) -> Resim:
    """Run the simulator from ``origin_ns`` to ``end_ns`` on the recording's inputs.

    When the recording has its cameras' ``camera_info`` (one per frame sent), the
    robot is stepped at those frames' instants (the configured camera clocks undone)
    instead of at every frame the cameras' rates call for: a simulator running in
    real time skips the frames it is late for, and the controller's integration
    depends on where it steps."""
    instants = _frame_instants(settings, rec, origin_ns, end_ns)
    if instants:
        cams = msgspec.structs.replace(settings, cameras=())
        sim = CellSim(cams, config_dir, start_ns=origin_ns, render_frames=False)
    else:
        sim = CellSim(settings, config_dir, start_ns=origin_ns, render_frames=False)
    events = _inputs(settings, rec)
    probes = sorted({p for p in probes_ns or [] if origin_ns <= p <= end_ns})
    instants = _snap(instants, probes)
    frames = set(frame_stamps_ns or [])
    marks = sorted({*probes, *(f for f in frames if origin_ns <= f <= end_ns)})
    js: list[JointState] = []
    truth: list[JointState] = []
    status: list[tuple[int, str]] = []
    probe_t: list[int] = []
    probe_q: list[Array] = []
    skel: list[dict[str, Array]] = []
    moving: dict[int, Array] = {}
    ei, mi, si = 0, 0, 0
    t = origin_ns
    step = 10_000_000
    while t < end_ns:
        nxt = min(t + step, end_ns)
        if ei < len(events):
            nxt = min(nxt, max(events[ei][0] - 1, t))
        if mi < len(marks):
            nxt = min(nxt, marks[mi])
        if si < len(instants):
            nxt = min(nxt, instants[si])
        _collect(sim.advance(nxt), js, truth, status)
        t = nxt
        while si < len(instants) and instants[si] <= t:
            sim.step_to(instants[si])
            si += 1
        while ei < len(events) and events[ei][0] - 1 <= t:
            _apply(sim, events[ei][2])
            ei += 1
        while mi < len(marks) and marks[mi] <= t:
            m = marks[mi]
            mi += 1
            solids, skeletons = sim.moving_solids()
            if m in frames:
                moving[m] = solids
            if m in probes or not frames:
                probe_t.append(m)
                probe_q.append(sim.controller.link_angles())
                skel.append(
                    {
                        f"{tid}/{n}": p
                        for tid, (names, pos) in skeletons.items()
                        for n, p in zip(names, pos, strict=True)
                    }
                )
        if t >= end_ns:
            break
    names = list(sim.joint_names)
    return Resim(
        _series(js, names),
        _series(truth, names),
        np.array(probe_t, dtype=np.int64),
        np.array(probe_q).reshape(len(probe_q), len(names)),
        _skeleton_series(probe_t, skel),
        moving,
        status,
    )


def _frame_instants(
    settings: SimSettings, rec: RecordedStreams, origin_ns: int, end_ns: int
) -> list[int]:
    """The instants the recorded simulator stepped for camera frames: each frame's
    stamp with its camera's configured clock offset and drift taken out."""
    specs = {c.name: c for c in settings.cameras}
    out: set[int] = set()
    for cam, stamps in rec.frame_stamps_ns.items():
        spec = specs.get(cam)
        if spec is None:
            continue
        tm = spec.timing
        for st in stamps:
            # stamp = t + offset + (t - origin) drift  =>  t
            t = origin_ns + (st - origin_ns - tm.clock_offset_s * 1e9) / (
                1 + tm.clock_drift_ppm * 1e-6
            )
            out.add(round(t))
    # the ground truth of the first camera's frames carries their exact instants, also
    # of frames dropped or still in flight when the recorder stopped
    for series in (rec.markers, rec.truth_skeletons):
        if series is not None and out:
            out.update(int(t) for t in series.t_ns)
    return sorted(t for t in out if origin_ns <= t <= end_ns)


def _snap(instants: list[int], probes: list[int], tol_ns: int = 2000) -> list[int]:
    """Frame instants moved onto the probes within ``tol_ns`` of them: a camera's
    stamp went through a float (a few hundred ns off at epoch times) while the
    ground truth of the same frame carries the exact instant."""
    if not instants or not probes:
        return instants
    arr = np.array(instants, dtype=np.int64)
    pr = np.array(probes, dtype=np.int64)
    j = np.clip(np.searchsorted(arr, pr), 1, len(arr) - 1)
    near = np.where(np.abs(arr[j - 1] - pr) <= np.abs(arr[j] - pr), j - 1, j)
    close = np.abs(arr[near] - pr) <= tol_ns
    arr[near[close]] = pr[close]
    return sorted(set(arr.tolist()))


def _apply(sim: CellSim, msg: object) -> None:
    from bus.messages import DriverCommand, SpeedOverride

    if isinstance(msg, SpeedOverride):
        sim.set_override(msg.scale, msg.stop, msg.stamp_ns)
    elif isinstance(msg, DriverCommand):
        try:
            sim.command(msg)
        except ValueError:
            pass  # the simulator refused it when recorded too (counted by the node)


def _collect(
    outs: Sequence[object],
    js: list[JointState],
    truth: list[JointState],
    status: list[tuple[int, str]],
) -> None:
    for o in outs:
        stream = o.stream  # type: ignore[attr-defined]
        if stream == "robot/joint_state":
            js.append(o.msg)  # type: ignore[attr-defined]
        elif stream == "sim/truth/joint_state":
            truth.append(o.msg)  # type: ignore[attr-defined]
        elif stream == "robot/status":
            m: RobotStatus = o.msg  # type: ignore[attr-defined]
            status.append((m.stamp_ns, m.task))


def _series(msgs: list[JointState], names: list[str]) -> Series:
    t = np.array([m.stamp_ns for m in msgs], dtype=np.int64)
    q = np.array([m.position_rad for m in msgs], dtype=float).reshape(len(msgs), len(names))
    effort = None
    if msgs and all(len(m.effort_nm) == len(names) for m in msgs):
        effort = np.array([m.effort_nm for m in msgs], dtype=float)
    return Series(t, names, q, effort)


def _skeleton_series(t: list[int], frames: list[dict[str, Array]]) -> PointSeries | None:
    names = sorted({n for f in frames for n in f})
    if not names:
        return None
    pts = np.full((len(frames), len(names), 3), np.nan)
    for i, f in enumerate(frames):
        for n, p in f.items():
            pts[i, names.index(n)] = p
    return PointSeries(np.array(t, dtype=np.int64), names, pts)


@dataclass(frozen=True)
class Origin:
    """The simulation start in the recording's clock and how it was found."""

    start_ns: int
    method: str
    agreement: float  # fraction of recorded statuses whose task the re-simulation matches


def _agreement(
    rec_status: list[tuple[int, RobotStatus]], sim_status: list[tuple[int, str]]
) -> float:
    if not rec_status or not sim_status:
        return 0.0
    by_t = dict(sim_status)
    lo, hi = sim_status[0][0], sim_status[-1][0]
    inside = [(t, m.task) for t, m in rec_status if lo <= t <= hi]
    if not inside:
        return 0.0
    return sum(by_t.get(t) == task for t, task in inside) / len(inside)


def _transitions(items: list[tuple[int, str]]) -> list[tuple[int, str, str]]:
    return [
        (items[i][0], items[i - 1][1], items[i][1])
        for i in range(1, len(items))
        if items[i][1] != items[i - 1][1]
    ]


def find_origin(
    settings: SimSettings,
    config_dir: Path,
    rec: RecordedStreams,
    search_s: float = 30.0,
    first: Resim | None = None,
) -> Origin:
    """The simulation's start time in the recording's clock (module docstring).
    ``first``: a re-simulation from the first joint state already run (checked
    instead of a new one)."""
    start, end = rec.span_ns
    if not rec.status:
        return Origin(
            start, "first joint state (no robot/status to check it against)", float("nan")
        )
    prefix_end = min(end, start + int(_PREFIX_S * 1e9))
    rec_prefix = [(t, m) for t, m in rec.status if t <= prefix_end]
    if first is None:
        first = resimulate(settings, config_dir, rec, start, prefix_end)
    score = _agreement(rec_prefix, [(t, k) for t, k in first.status if t <= prefix_end])
    if score >= 0.99:
        return Origin(start, "first joint state (checked against robot/status)", score)
    period = int(1e9 / settings.joint_state_rate_hz)
    # The simulator's transitions from origin 0 shifted onto the recorded ones.
    base = resimulate(settings, config_dir, rec, 0, int((search_s + _PREFIX_S) * 1e9))
    sim_tr = _transitions(base.status)
    rec_tr = _transitions([(t, m.task) for t, m in rec_prefix])
    votes: Counter[int] = Counter()
    for tr, a, b in rec_tr:
        for ts, a2, b2 in sim_tr:
            o = tr - ts
            if (a, b) == (a2, b2) and start - search_s * 1e9 <= o <= start:
                votes[start - round((start - o) / period) * period] += 1
    best = Origin(start, "first joint state (robot/status disagrees; no better origin)", score)
    for o, _ in votes.most_common(3):
        trial = resimulate(settings, config_dir, rec, o, prefix_end)
        s = _agreement(rec_prefix, trial.status)
        if s > best.agreement:
            best = Origin(
                o,
                f"robot/status task transitions ({(start - o) / 1e9:.3f} s before the "
                "first joint state)",
                s,
            )
    return best


class JointRunner:
    """Only the encoders' joint states of a re-simulation (no people, no messages):
    the robot stepped at the same instants as by :func:`resimulate` (the joint-state
    period and the recorded frames), the recorded overrides and commands applied
    the same way; about fifteen times faster. :meth:`run` can change the
    controller's settings from a checkpoint taken just before ``checkpoint_ns``
    (the run is the same up to there whatever they are, if the speed scale never
    fell before it), for fits that re-simulate many times."""

    def __init__(
        self,
        settings: SimSettings,
        config_dir: Path,
        rec: RecordedStreams,
        origin_ns: int,
        end_ns: int,
        checkpoint_ns: int | None = None,
    ) -> None:
        quiet = msgspec.structs.replace(settings, people=(), cameras=())
        self.sim = CellSim(quiet, config_dir, start_ns=origin_ns, render_frames=False)
        period = int(1e9 / settings.joint_state_rate_hz)
        js = list(range(origin_ns, end_ns + 1, period))
        frames = _frame_instants(settings, rec, origin_ns, end_ns)
        if not frames and settings.cameras:  # the cameras' own schedule, as CellSim steps
            for c in settings.cameras:
                k = 0
                while (t := origin_ns + int(k * 1e9 / c.fps)) <= end_ns:
                    frames.append(t)
                    k += 1
        self.steps = sorted(set(js) | set(frames))
        self.js = set(js)
        self.events = _inputs(settings, rec)
        self.names = list(self.sim.joint_names)
        self.t_out: list[int] = []
        self.q_out: list[Array] = []
        self.k, self.ei = 0, 0
        if checkpoint_ns is not None:
            self._advance(self.sim, checkpoint_ns, self.t_out, self.q_out)

    def _advance(self, sim: CellSim, until_ns: int, t_out: list[int], q_out: list[Array]) -> None:
        while self.k < len(self.steps) and self.steps[self.k] < until_ns:
            t = self.steps[self.k]
            while self.ei < len(self.events) and self.events[self.ei][0] - 1 < t:
                _apply(sim, self.events[self.ei][2])
                self.ei += 1
            sim.step_to(t)
            if t in self.js:
                t_out.append(t)
                q_out.append(sim.controller.measured())
            self.k += 1

    def run(self, controller: ControllerSettings | None = None) -> Series:
        """The joint states to the end, with ``controller`` from the checkpoint on."""
        sim = copy.deepcopy(self.sim)
        k, ei = self.k, self.ei
        if controller is not None:
            c = sim.controller
            c.settings = controller
            c.brake_decel = c.amax * controller.brake_decel_factor
        t_out, q_out = list(self.t_out), list(self.q_out)
        self._advance(sim, 1 << 62, t_out, q_out)
        self.k, self.ei = k, ei
        n = len(self.names)
        return Series(
            np.array(t_out, dtype=np.int64), self.names, np.array(q_out).reshape(len(q_out), n)
        )


def fast_joints(
    settings: SimSettings,
    config_dir: Path,
    rec: RecordedStreams,
    origin_ns: int,
    end_ns: int,
) -> Series:
    """The encoders' joint states of a re-simulation (:class:`JointRunner`)."""
    return JointRunner(settings, config_dir, rec, origin_ns, end_ns).run()
