"""The demo's report: every figure from the run's recording and the simulator's truth.

Safety is judged independently of what the supervisor saw, with the safety-check's
:class:`~tools.safety_check.core.Checker`: at every recorded joint state the true
link angles and their velocities (differences of ``sim/truth/joint_state``), the true
people (``sim/truth/skeletons``, velocities from their frame differences) and the
override then in force. A violation is a moment when the robot moves, no stop is in
force, and some body/robot capsule pair is closer than the protective separation
distance at the robot's actual motion (the people's positions exact: no ``Z_d`` for
them, which is the tracker's uncertainty); violations less than 0.5 s apart are one
episode, reported with the ages of the override in force and of the truth (which link
of the chain was late), and the smallest margin ``S - S_p`` at such moments is the
run's distance from one. A slow-down is the override falling from 0.9
or more to below 0.9 (not to 0), a stop its falling to 0 for a person (not for a stale
input), each while someone was tracked in the last second; a stop episode counts
once, as the person's, if any decision holding it was for the person. Parts: virtual ones from
``ar/events`` (``placed``), real ones from ``sim/truth/parts`` (moved off their start;
placed when resting over the fixture at the end).
"""

from __future__ import annotations

import base64
import html
import json
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bus import Codec
from bus.mcap_reader import RecordingReader
from bus.messages import (
    ArEvent,
    ArmEstimate,
    CameraInfo,
    CommandResult,
    CompressedImage,
    HealthSummary,
    Heartbeat,
    JointState,
    Person,
    RobotCommand,
    SkeletonJoint,
    Skeletons,
    SpeedOverride,
    TruthPoints,
)
from kinematics import ThreePointPose
from kinematics.robot_config import RobotConfig
from safety import SafetyConfig
from tools.demo.cost import ServiceCost
from tools.demo.cycle_time import CycleTime
from tools.demo.latency import FrameLatency, summary_ms
from tools.demo.plots import cost_table, latency_png, picture_png, plot_png
from tools.safety_check.core import Checker

__all__ = ["DemoFigures", "analyse", "write_report"]

#: A joint moving faster than this counts as the robot moving (rad/s).
MOVING_RAD_S = 0.02


@dataclass
class DemoFigures:
    """What the run did (all from the recording)."""

    t_s: list[float] = field(default_factory=list)
    scale: list[float] = field(default_factory=list)
    separation: list[float] = field(default_factory=list)
    sp: list[float] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)
    snapshots: list[tuple[float, str, bytes]] = field(default_factory=list)
    latency_ms: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    tracking_error_m: list[tuple[float, float]] = field(default_factory=list)
    report: dict[str, Any] = field(default_factory=dict)


def _nearest(by_stamp: dict[int, Any], stamp_ns: int, tol_ns: int = 2_000_000) -> Any:
    """The entry stamped within ``tol_ns`` of ``stamp_ns`` (stamps of one exposure can
    differ by rounding), or None."""
    if not by_stamp:
        return None
    best = min(by_stamp, key=lambda k: abs(k - stamp_ns))
    return by_stamp[best] if abs(best - stamp_ns) <= tol_ns else None


#: Violations this close together (s) are one episode.
_EPISODE_GAP_S = 0.5


def _note_violation(
    episodes: list[dict[str, Any]],
    t: float,
    joints: JointState,
    override: SpeedOverride,
    truth: Skeletons | None,
    res: Any,
) -> None:
    """Add a violating joint state to its episode: when, how close, and how old the
    override in force and the true people were at that joint state (s), so that a
    report says which link of the chain was late."""
    last = episodes[-1] if episodes else None
    if last is None or t - last["end_s"] > _EPISODE_GAP_S:
        last = {
            "start_s": round(t, 3),
            "end_s": t,
            "samples": 0,
            "min_separation_m": float("inf"),
            "override_scale": override.scale,
            "override_reason": override.reason[:80],
            "max_override_age_s": 0.0,
            "max_truth_age_s": 0.0,
        }
        episodes.append(last)
    last["end_s"] = round(t, 3)
    last["samples"] += 1
    last["min_separation_m"] = round(min(last["min_separation_m"], res.limiting_separation_m), 4)
    last["max_override_age_s"] = round(
        max(last["max_override_age_s"], (joints.stamp_ns - override.stamp_ns) / 1e9), 4
    )
    if truth is not None:
        last["max_truth_age_s"] = round(
            max(last["max_truth_age_s"], (joints.stamp_ns - truth.stamp_ns) / 1e9), 4
        )


def _rms(values: list[float], mean: bool = False) -> float | None:
    if not values:
        return None
    v = np.asarray(values)
    return round(float(v.mean() if mean else np.sqrt(np.mean(v**2))), 4)


def _mpjpe(tracked: Skeletons, truth: Skeletons) -> float | None:
    """Mean joint error of the tracked person nearest each true one (common joints)."""
    errors = []
    for true in truth.people:
        tj = {j.name: np.asarray(j.position_m) for j in true.joints}
        best = None
        for p in tracked.people:
            pj = {j.name: np.asarray(j.position_m) for j in p.joints}
            common = [n for n in pj if n in tj]
            if common:
                e = float(np.mean([np.linalg.norm(pj[n] - tj[n]) for n in common]))
                best = e if best is None else min(best, e)
        if best is not None:
            errors.append(best)
    return float(np.mean(errors)) if errors else None


#: Tracked people whose spine base is this close to the robot base (horizontally) are
#: near it, for the low-confidence joints' error, m.
NEAR_ROBOT_M = 1.5


def _low_confidence_errors(
    tracked: Skeletons, truth: Skeletons, below: float, near_m: float
) -> list[float]:
    """Distances (m) from the truth of the joints tracked with confidence ``below``, of
    people near the robot, each tracked person matched to the true one of the nearest
    spine base."""
    out: list[float] = []
    true = [{j.name: np.asarray(j.position_m) for j in p.joints} for p in truth.people]
    for p in tracked.people:
        pj = {j.name: (np.asarray(j.position_m), j.confidence) for j in p.joints}
        if not true or "spine_base" not in pj:
            continue
        base = pj["spine_base"][0]
        if float(np.linalg.norm(base[:2])) > near_m:
            continue
        tj = min(true, key=lambda q: float(np.linalg.norm(q.get("spine_base", base) - base)))
        out += [
            float(np.linalg.norm(pos - tj[name]))
            for name, (pos, conf) in pj.items()
            if conf < below and name in tj
        ]
    return out


def _spread(values: list[float]) -> dict[str, float | int] | None:
    """n, median, p99 and max of ``values`` (m), None without any."""
    if not values:
        return None
    v = np.asarray(values)
    return {
        "n": len(v),
        "p50_m": round(float(np.median(v)), 4),
        "p99_m": round(float(np.percentile(v, 99)), 4),
        "max_m": round(float(v.max()), 4),
    }


def _truth_with_velocity(prev: Skeletons | None, cur: Skeletons) -> Skeletons:
    """``cur`` with joint velocities from the frame before (the truth has none)."""
    if prev is None or cur.stamp_ns <= prev.stamp_ns:
        return cur
    dt = (cur.stamp_ns - prev.stamp_ns) / 1e9
    old = {(p.track_id, j.name): j.position_m for p in prev.people for j in p.joints}
    people = []
    for p in cur.people:
        joints = []
        for j in p.joints:
            o = old.get((p.track_id, j.name))
            v = (
                (0.0, 0.0, 0.0)
                if o is None
                else tuple((a - b) / dt for a, b in zip(j.position_m, o, strict=True))
            )
            joints.append(SkeletonJoint(name=j.name, position_m=j.position_m, velocity_m_s=v))  # type: ignore[arg-type]
        people.append(Person(track_id=p.track_id, joints=tuple(joints)))
    return Skeletons(stamp_ns=cur.stamp_ns, frame_id=cur.frame_id, people=tuple(people))


def analyse(
    recording: Path,
    safety: SafetyConfig,
    robot: RobotConfig,
    fixture_center_m: tuple[float, float, float],
    fixture_half_m: float,
    overlay_camera: str,
    tracker_cameras: Mapping[str, str] | None = None,
) -> DemoFigures:
    """Read ``recording`` once and compute the report's figures.

    Args:
        recording: The run's MCAP file.
        safety: The safety configuration the cell ran.
        robot: The robot description.
        fixture_center_m: Centre of the fixture real parts are placed in, metres.
        fixture_half_m: Half its width, metres.
        overlay_camera: The camera whose AR overlay is shown.
        tracker_cameras: Skeleton tracker instance -> its camera
            (:func:`tools.demo.latency.tracker_cameras` of the cell config's
            ``[services]``), naming the depth frame -> override latency per camera; a
            tracker not listed is named by its instance.
    """
    codec = Codec()
    frame_latency = FrameLatency(dict(tracker_cameras or {}))
    cost = ServiceCost()
    checker = Checker(safety, robot, exact_truth=True)  # the simulator's people
    cycle = CycleTime()
    person_decisions = planned_decisions = 0
    fig = DemoFigures()
    t0: int | None = None
    override: SpeedOverride | None = None
    truth: Skeletons | None = None
    truth_prev: Skeletons | None = None
    body = None
    q_prev: tuple[int, np.ndarray] | None = None
    last_health: HealthSummary | None = None
    people_seen_t: float | None = None
    stop_counted = False
    violations = slowdowns = stops = 0
    episodes: list[dict[str, Any]] = []
    min_sep = float("inf")
    min_margin, min_margin_t = 1.0, None
    first_parts: dict[str, np.ndarray] = {}
    last_parts: dict[str, np.ndarray] = {}
    placed_virtual = 0
    want_snap = {"start"}
    truth_markers: dict[int, np.ndarray] = {}
    truth_people: dict[int, Skeletons] = {}
    assert robot.markers is not None
    tool_from_markers = ThreePointPose(robot.markers)
    arm_err: list[float] = []
    skel_err: list[float] = []
    low_conf_err: list[float] = []
    #: Frames each camera sent (its camera_info, one per depth frame), and skeleton
    #: messages each tracker published.
    sent: dict[str, int] = {}
    tracked: dict[str, int] = {}
    for m in RecordingReader(recording).messages():
        stream = m.key.split("/", 2)[2] if m.key.count("/") >= 2 else m.key
        msg: Any
        try:
            if stream == "safety/speed_override":
                msg = codec.decode(m.data, SpeedOverride, m.encoding)
            elif stream == "sim/truth/skeletons":
                msg = codec.decode(m.data, Skeletons, m.encoding)
            elif stream == "sim/truth/joint_state":
                msg = codec.decode(m.data, JointState, m.encoding)
            elif stream == "human/skeletons":
                msg = codec.decode(m.data, Skeletons, m.encoding)
            elif stream in ("sim/truth/parts", "sim/truth/markers"):
                msg = codec.decode(m.data, TruthPoints, m.encoding)
            elif stream == "ar/events":
                msg = codec.decode(m.data, ArEvent, m.encoding)
            elif stream == "monitor/health":
                msg = codec.decode(m.data, HealthSummary, m.encoding)
            elif stream.startswith("health/"):
                msg = codec.decode(m.data, Heartbeat, m.encoding)
            elif stream.startswith("camera/") and stream.endswith("/camera_info"):
                msg = codec.decode(m.data, CameraInfo, m.encoding)
            elif stream == f"camera/{overlay_camera}/overlay_jpeg":
                msg = codec.decode(m.data, CompressedImage, m.encoding)
            elif stream == "tracking/arm":
                msg = codec.decode(m.data, ArmEstimate, m.encoding)
            elif stream == "robot/command":
                msg = codec.decode(m.data, RobotCommand, m.encoding)
            elif stream.startswith("commands/") and stream.endswith("/result"):
                msg = codec.decode(m.data, CommandResult, m.encoding)
            else:
                continue
        except (ValueError, TypeError):  # a damaged message: skipped, counted
            fig.report.setdefault("undecodable", 0)
            fig.report["undecodable"] += 1
            continue
        stamp = m.log_time_ns
        if t0 is None:
            t0 = stamp
        t = (stamp - t0) / 1e9
        sensor_ns = getattr(msg, "stamp_ns", None)
        if sensor_ns and stream in ("human/skeletons", "tracking/arm", "human/gestures"):
            fig.latency_ms[f"{stream} (sensor -> recorder)"].append((stamp - sensor_ns) / 1e6)
        if isinstance(msg, RobotCommand):
            cycle.on_robot_command(msg)
        elif isinstance(msg, CommandResult):
            cycle.on_result(msg, t)
        elif isinstance(msg, SpeedOverride):
            if msg.limiting_pair is not None:
                person_decisions += 1
                planned_decisions += msg.motion_bound_stamp_ns is not None
            frame_latency.on_override(msg.skeletons_stamp_ns, stamp)
            prev_ov, override = override, msg
            person_near = people_seen_t is not None and t - people_seen_t < 1.0
            fail_safe = "stale" in msg.reason or "no " in msg.reason[:25]
            was_stop = prev_ov is not None and (prev_ov.stop or prev_ov.scale == 0.0)
            now_stop = msg.stop or msg.scale == 0.0
            if now_stop and not was_stop:
                stop_counted = False  # a new stop episode
            # A stop is the person's if, while it lasts, some decision holding it is
            # theirs (a stop for a stale input can turn into one for a person).
            if person_near and not fail_safe and now_stop and not stop_counted:
                stop_counted = True
                stops += 1
                fig.events.append((t, "stop: " + msg.reason[:70]))
                want_snap.add("stop")
            elif (
                person_near
                and prev_ov is not None
                and prev_ov.scale >= 0.9
                and 0.0 < msg.scale < 0.9
            ):
                slowdowns += 1
                fig.events.append((t, f"slow-down to {msg.scale:.2f}: {msg.reason[:60]}"))
            fig.t_s.append(t)
            fig.scale.append(msg.scale)
            fig.separation.append(msg.separation_m if msg.separation_m is not None else np.nan)
            fig.sp.append(
                msg.protective_distance_m if msg.protective_distance_m is not None else np.nan
            )
            if msg.skeletons_stamp_ns:
                fig.latency_ms["skeleton -> override"].append(
                    (msg.stamp_ns - msg.skeletons_stamp_ns) / 1e6
                )
        elif isinstance(msg, Skeletons) and stream == "human/skeletons":
            frame_latency.on_skeletons(msg.source, msg.stamp_ns, stamp)
            tracked[msg.source] = tracked.get(msg.source, 0) + 1
            if msg.people:
                people_seen_t = t
            true = _nearest(truth_people, msg.stamp_ns)
            if true is not None:
                e = _mpjpe(msg, true)
                if e is not None:
                    skel_err.append(e)
                    fig.tracking_error_m.append((t, e))
                low_conf_err += _low_confidence_errors(
                    msg, true, safety.ssm.min_joint_confidence, NEAR_ROBOT_M
                )
        elif isinstance(msg, Skeletons):
            truth_people[msg.stamp_ns] = msg
            if len(truth_people) > 100:
                del truth_people[min(truth_people)]
            truth_prev, truth = truth, msg
            body = checker.body(_truth_with_velocity(truth_prev, truth)) if truth.people else None
        elif isinstance(msg, JointState):
            cycle.on_joint_state(msg)
            q = np.asarray(msg.position_rad, dtype=float)
            if q_prev is not None and body is not None and len(body) and override is not None:
                dt = (msg.stamp_ns - q_prev[0]) / 1e9
                if dt > 0:
                    qd = (q - q_prev[1]) / dt
                    moving = bool(np.max(np.abs(qd)) > MOVING_RAD_S)
                    res = checker.pairs(body, q, qd)
                    min_sep = min(min_sep, res.min_separation_m)
                    in_stop = override.stop or override.scale == 0.0
                    if moving and not in_stop:
                        # Only a new smallest margin costs a bisection.
                        margin = checker.margin(body, q, qd, below=min_margin)
                        if margin is not None:
                            min_margin, min_margin_t = margin, t
                    if moving and not in_stop and res.override < 0.0:
                        violations += 1
                        _note_violation(episodes, t, msg, override, truth, res)
            q_prev = (msg.stamp_ns, q)
        elif isinstance(msg, TruthPoints) and stream == "sim/truth/parts":
            for n, p in zip(msg.names, msg.positions_m, strict=True):
                first_parts.setdefault(n, np.asarray(p))
                last_parts[n] = np.asarray(p)
        elif isinstance(msg, TruthPoints):
            truth_markers[msg.stamp_ns] = np.asarray(msg.positions_m)
            if len(truth_markers) > 100:
                del truth_markers[min(truth_markers)]
        elif isinstance(msg, ArmEstimate):
            pts = _nearest(truth_markers, msg.stamp_ns)
            if pts is not None and msg.tool_position_m is not None:
                tool = tool_from_markers.tool_pose(pts)[:3, 3]
                arm_err.append(float(np.linalg.norm(np.asarray(msg.tool_position_m) - tool)))
        elif isinstance(msg, ArEvent):
            fig.events.append((t, f"virtual part {msg.part}: {msg.kind} {msg.reason}".strip()))
            if msg.kind == "placed":
                placed_virtual += 1
                want_snap.add("placed")
            if msg.kind == "created":
                want_snap.add("created")
        elif isinstance(msg, HealthSummary):
            last_health = msg
        elif isinstance(msg, Heartbeat):
            cost.on_heartbeat(msg)
        elif isinstance(msg, CameraInfo):
            frame_latency.on_camera_info(stream.split("/")[1], msg.stamp_ns, stamp)
            sent[stream.split("/")[1]] = sent.get(stream.split("/")[1], 0) + 1
        elif isinstance(msg, CompressedImage):
            for label in sorted(want_snap):
                fig.snapshots.append((t, label, msg.data))
            want_snap.clear()
            fig.report["last_overlay"] = msg.data
    fig.latency_ms.update(frame_latency.report_entries())
    picked = [n for n in first_parts if np.linalg.norm(last_parts[n] - first_parts[n]) > 0.05]
    fixture = np.asarray(fixture_center_m)
    in_fixture = [
        n for n in picked if np.max(np.abs(last_parts[n][:2] - fixture[:2])) <= fixture_half_m
    ]
    services = {}
    if last_health is not None:
        services = {
            s.service: {"healthy": s.healthy, "status": s.status, "restarts": s.restarts}
            for s in last_health.services
        }
    fig.report.update(
        {
            "safety": {
                "violations": violations,
                "slowdowns": slowdowns,
                "stops": stops,
                "min_separation_m": None if not np.isfinite(min_sep) else round(float(min_sep), 4),
                # smallest S - S_p at the robot's actual motion while it moved with no
                # stop in force (below 0: a violation; None: never below 1 m)
                "min_margin_m": round(min_margin, 4) if min_margin_t is not None else None,
                "min_margin_at_s": None if min_margin_t is None else round(min_margin_t, 2),
                "violation_episodes": episodes,
                # decisions for a person that bounded the robot by its planned motion
                "person_decisions": person_decisions,
                "planned_motion_share": round(planned_decisions / person_decisions, 3)
                if person_decisions
                else None,
            },
            "assembly": {
                "virtual_parts_placed": placed_virtual,
                "real_parts_picked": len(picked),
                "real_parts_placed": len(in_fixture),
                "cycle_time": cycle.figures(robot),
            },
            "tracking": {
                "arm_tool_rms_m": _rms(arm_err),
                "arm_estimates": len(arm_err),
                "skeleton_mpjpe_m": _rms(skel_err, mean=True),
                "skeleton_frames": len(skel_err),
                # what the safety config's unknown_position_uncertainty_m must cover
                "low_confidence_near_robot_m": _spread(low_conf_err),
                "frames": {
                    camera: {
                        "sent": sent.get(camera, 0),
                        "tracked": tracked.get(tracker, 0),
                        "tracked_share": round(tracked.get(tracker, 0) / sent[camera], 3)
                        if sent.get(camera)
                        else None,
                    }
                    for tracker, camera in (tracker_cameras or {}).items()
                },
            },
            "services": services,
            "duration_s": round(fig.t_s[-1] if fig.t_s else 0.0, 2),
            "latency_ms": {k: summary_ms(v) for k, v in fig.latency_ms.items() if v},
            "services_cost": cost.report(),
        }
    )
    return fig


def write_report(fig: DemoFigures, out_dir: Path, picture: Path | None = None) -> Path:
    """``report.json``, ``report.html`` (self-contained) and ``demo.png``; the HTML's path."""
    report = {k: v for k, v in fig.report.items() if k != "last_overlay"}
    (out_dir / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    plot = plot_png(fig)
    snaps = "".join(
        f'<figure><img src="data:image/jpeg;base64,{base64.b64encode(d).decode()}" width="480">'
        f"<figcaption>{html.escape(label)} at {t:.1f} s</figcaption></figure>"
        for t, label, d in fig.snapshots[:6]
    )
    events = "".join(f"<li>{t:6.1f} s: {html.escape(e)}</li>" for t, e in fig.events[:200])
    body = f"""<!doctype html><html><head><meta charset="utf-8"><title>hricell demo report</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto}}
figure{{display:inline-block;margin:4px}} pre{{background:#f4f4f4;padding:1em}}
td,th{{padding:2px 10px;text-align:right}} td:first-child,th:first-child{{text-align:left}}</style>
</head><body>
<h1>hricell demo</h1>
<p>Every figure below comes from this run's recording (<code>recording.mcap</code>) and the
simulator's ground truth in it.</p>
<h2>Figures</h2><pre>{html.escape(json.dumps(report, indent=2))}</pre>
<h2>Separation, S_p and the speed override</h2>
<img src="data:image/png;base64,{base64.b64encode(plot).decode()}" width="900">
<h2>Latency (to the recorder's receipt: each tracker's output from its sensor stamp; each
override from the skeletons it used; each depth frame to its first override, from the
frame's stamp and from its publication)</h2>
<img src="data:image/png;base64,{base64.b64encode(latency_png(fig)).decode()}" width="900">
<h2>Cost per service (from its heartbeats: CPU seconds per second, resident set)</h2>
{cost_table(fig)}
<h2>The AR overlay at key moments</h2>{snaps or "<p>(no overlay frames recorded)</p>"}
<h2>Events</h2><ul>{events}</ul></body></html>"""
    path = out_dir / "report.html"
    path.write_text(body)
    picture_png(fig, plot, out_dir / "demo.png")
    if picture is not None:
        picture.parent.mkdir(parents=True, exist_ok=True)
        picture.write_bytes((out_dir / "demo.png").read_bytes())
    return path
