"""Tracker glitches injected into a shared real recording (Kinect v2, Ges01_wavehand):
a hand teleported 2 m for one frame, a body swapped for another 1.5 m away, a spine
base jumping to the sensor for two frames. The supervisor never allows more speed at
an implausible frame than at the plausible frame before it (and without the check it
does), and safety-check counts every glitch as implausible, not as a violation."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np
import pytest

from bus.messages import JointState, Skeletons
from kinematics import load_robot_config
from safety import SafetyCore, load_safety_config
from tools.safety_check import CheckSettings, load_skeleton_stream, run_check
from tools.safety_check.command import DEFAULT_CONFIG, DEFAULT_ROBOT
from tools.safety_check.streams import SkeletonStream

RECORDING = "labanotation_kinectv2/Ges01_wavehand.csv"


def _moved(msg: Skeletons, shift: dict[str, tuple[float, float, float]] | None = None,
           to: dict[str, tuple[float, float, float]] | None = None) -> Skeletons:  # fmt: skip
    """``msg`` with some joints shifted (``shift``) or put elsewhere (``to``); a key
    ``*`` shifts every joint."""
    people = []
    for p in msg.people:
        joints = []
        for j in p.joints:
            pos = np.asarray(j.position_m, dtype=float)
            d = (shift or {}).get(j.name, (shift or {}).get("*"))
            if d is not None:
                pos = pos + np.asarray(d)
            if to and j.name in to:
                pos = np.asarray(to[j.name], dtype=float)
            joints.append(msgspec.structs.replace(j, position_m=tuple(pos.tolist())))
        people.append(msgspec.structs.replace(p, joints=tuple(joints)))
    return msgspec.structs.replace(msg, people=tuple(people))


@pytest.fixture
def glitched(shared_data: Path) -> tuple[SkeletonStream, dict[int, str]]:
    stream = load_skeleton_stream(shared_data / RECORDING)
    msgs = list(stream.messages)
    assert len(msgs) > 120 and all(m.people for m in msgs[30:120])
    glitches = {
        40: "hand teleported",
        80: "body swapped",
        110: "spine at the sensor",
        111: "spine at the sensor",
    }
    msgs[40] = _moved(msgs[40], shift={"hand_right": (0.0, 2.0, 0.0)})
    msgs[80] = _moved(msgs[80], shift={"*": (0.0, 1.5, 0.0)})
    # the virtual sensor looks along the robot's +x from behind the person
    for k in (110, 111):
        msgs[k] = _moved(msgs[k], to={"spine_base": (0.3, 0.0, 0.9)})
    return SkeletonStream(stream.name, stream.path, stream.layout, msgs), glitches


def _targets(stream: SkeletonStream, plausibility: bool) -> list[float]:
    """The supervisor's allowed override at each skeleton frame, the robot moving at
    half its speed limits in a fixed pose (no limiter in between: the target)."""
    config = load_safety_config(DEFAULT_CONFIG)
    if not plausibility:
        config = msgspec.structs.replace(
            config, plausibility=msgspec.structs.replace(config.plausibility, enabled=False)
        )
    robot = load_robot_config(DEFAULT_ROBOT)
    core = SafetyCore(config, robot)
    vmax = np.array([j.velocity_rad_s for j in robot.joints])
    out = []
    for msg in stream.messages:
        js = JointState(
            stamp_ns=msg.stamp_ns,
            names=tuple(j.name for j in robot.joints),
            position_rad=(0.0, 0.3, 0.0, 0.0, -1.2, 0.0),
            velocity_rad_s=tuple((0.5 * vmax).tolist()),
        )
        core.step(msg.stamp_ns, skeletons=msg, joint_state=js)
        out.append(core.status.target)
    return out


def test_the_supervisor_never_allows_more_speed_at_a_glitch(
    glitched: tuple[SkeletonStream, dict[int, str]],
) -> None:
    stream, glitches = glitched
    with_check = _targets(stream, plausibility=True)
    without = _targets(stream, plausibility=False)
    for k, what in glitches.items():
        assert with_check[k] <= with_check[k - 1] + 1e-9, (what, k, with_check[k - 1 : k + 1])
    # the test can fail: taken as reported, some glitch lets the robot run faster
    assert any(without[k] > without[k - 1] + 1e-6 for k in glitches), [
        (without[k - 1], without[k]) for k in glitches
    ]


def test_safety_check_counts_the_glitches_apart(
    glitched: tuple[SkeletonStream, dict[int, str]],
) -> None:
    stream, glitches = glitched
    config = load_safety_config(DEFAULT_CONFIG)
    for latency in (0.0, 0.03):
        r = run_check(stream, config, DEFAULT_ROBOT, CheckSettings(latency_s=latency))
        assert r.violations == 0, (latency, r)
        # each glitch frame, and the frame after it whose velocity jumps back
        assert r.implausible_frames >= len(glitches), r.implausible_frames
        assert r.to_json()["implausible_frames"] == r.implausible_frames
    clean = run_check(load_skeleton_stream(stream.path), config, DEFAULT_ROBOT)
    assert clean.implausible_frames < r.implausible_frames


def test_a_person_appearing_from_nowhere_is_not_judged_as_motion(shared_data: Path) -> None:
    """P1_1_1_p21 starts with empty frames; its person appears at 0.69 s with the hands
    0.6 m from the arm. With 30 ms latency and a fast resume the robot is moving then,
    before the supervisor has the frame: cycles the check cannot judge, counted apart."""
    config = load_safety_config(DEFAULT_CONFIG)
    fast = msgspec.structs.replace(
        config,
        hysteresis=msgspec.structs.replace(
            config.hysteresis, resume_hold_s=0.2, max_rise_per_s=4.0
        ),
    )
    stream = load_skeleton_stream(shared_data / "msrc12_kinectv1/P1_1_1_p21.csv")
    r = run_check(stream, fast, DEFAULT_ROBOT, CheckSettings(latency_s=0.03, max_seconds=1.5))
    assert r.violations == 0 and r.implausible_frames == 0
    assert r.violations_at_implausible >= 1
    assert r.min_margin_m is not None and r.min_margin_m >= 0.0  # judged cycles only
