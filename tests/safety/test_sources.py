"""Skeletons from several trackers (one per camera): held per source, each checked for
freshness, everyone any of them tracks evaluated, and the robot stopped when any
source is stale, invalid or has not sent yet."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.messages import JointState, Person, SkeletonJoint, Skeletons
from configs import CONFIGS_DIR
from kinematics import load_robot_config
from kinematics.body import standing_pose
from safety import SafetyCore, capsules_from_skeletons, load_safety_config
from safety.skeleton_sources import SkeletonSources, merge_bodies
from services.safety_supervisor import SupervisorCore, SupervisorSettings

ROBOT = load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml")
CONFIG = load_safety_config(CONFIGS_DIR / "safety.toml")
NAMES = tuple(j.name for j in ROBOT.joints)
T0 = 1_700_000_000_000_000_000
MS = 1_000_000
CAMS = ("skeleton_cam0", "skeleton_cam1")


def person(x_m: float, y_m: float = 0.0, track_id: int = 1) -> Person:
    return Person(
        track_id=track_id,
        joints=tuple(
            SkeletonJoint(
                name=n,  # type: ignore[arg-type]
                position_m=(float(p[0] + x_m), float(p[1] + y_m), float(p[2])),
                velocity_m_s=(-0.2, 0.0, 0.0),
                covariance_m2=(1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 1e-4),
            )
            for n, p in standing_pose().items()
        ),
    )


def seen(t_ns: int, source: str, *people: Person) -> Skeletons:
    return Skeletons(stamp_ns=t_ns, frame_id="base", people=people, source=source)


def joints(t_ns: int) -> JointState:
    return JointState(
        stamp_ns=t_ns,
        names=NAMES,
        position_rad=(0.0, 0.2, -0.1, 0.0, -0.5, 0.0),
        velocity_rad_s=(0.3, 0.2, 0.1, 0.0, 0.0, 0.0),
    )


def _both_fresh(core: SafetyCore, steps: int, x0: float = 3.0, x1: float = 3.2) -> int:
    """Both cameras see someone every 33 ms, joints every 10 ms; returns the last tick."""
    t = T0
    for k in range(steps):
        t = T0 + k * 10 * MS
        if k % 3 == 0:
            core.step(t, skeletons=seen(t, CAMS[0], person(x0)))
            core.step(t, skeletons=seen(t, CAMS[1], person(x1, 0.5)))
        out = core.step(t, joint_state=joints(t))
    assert not out.stop and out.scale > 0.0, out.reason
    return t


def test_a_stale_second_source_stops_the_robot_while_the_first_stays_fresh() -> None:
    core = SafetyCore(CONFIG, ROBOT, CAMS)
    t = _both_fresh(core, 300)
    last_cam1 = t - (t - T0) % (30 * MS)
    while True:  # cam0 keeps sending, cam1's tracker has gone silent
        t += 10 * MS
        if (t - T0) % (30 * MS) == 0:
            core.step(t, skeletons=seen(t, CAMS[0], person(3.0)))
        out = core.step(t, joint_state=joints(t))
        if (t - last_cam1) / 1e9 > CONFIG.freshness.skeletons_max_age_s + 1e-9:
            assert out.stop and out.scale == 0.0
            assert "skeletons stale" in out.reason and "skeleton_cam1" in out.reason
            assert "skeleton_cam0" not in out.reason
            # The decision's skeleton stamp is the stalest source's.
            assert out.skeletons_stamp_ns == last_cam1
            break
        assert not out.stop


def test_an_expected_source_that_never_sent_keeps_the_robot_stopped() -> None:
    core = SafetyCore(CONFIG, ROBOT, CAMS)
    for k in range(400):
        t = T0 + k * 10 * MS
        sk = seen(t, CAMS[0], person(4.0)) if k % 3 == 0 else None
        out = core.step(t, skeletons=sk, joint_state=joints(t))
        assert out.stop and "no skeletons from 'skeleton_cam1' yet" in out.reason
    # Once it sends, the robot may start (after the limiter's hold).
    for k in range(400, 800):
        t = T0 + k * 10 * MS
        if k % 3 == 0:
            core.step(t, skeletons=seen(t, CAMS[0], person(4.0)))
            core.step(t, skeletons=seen(t, CAMS[1], person(4.0)))
        out = core.step(t, joint_state=joints(t))
    assert not out.stop and out.scale > 0.0


def test_an_unlisted_source_is_held_once_seen_and_must_stay_fresh() -> None:
    core = SafetyCore(CONFIG, ROBOT)  # nothing declared: sources are learnt
    t = _both_fresh(core, 300)
    t += 200 * MS  # neither sends any more
    out = core.step(t, joint_state=joints(t))
    assert out.stop and out.reason.count("skeletons stale") == 2


def test_a_source_the_cell_does_not_list_is_not_taken() -> None:
    # A stray publisher would otherwise be held for good and stop the robot for ever.
    core = SafetyCore(CONFIG, ROBOT, CAMS)
    t = _both_fresh(core, 300)
    core.step(t, skeletons=seen(t, "stray", person(4.0)))
    for k in range(1, 31):
        t += 10 * MS
        if k % 3 == 0:
            core.step(t, skeletons=seen(t, CAMS[0], person(4.0)))
            core.step(t, skeletons=seen(t, CAMS[1], person(4.0)))
        out = core.step(t, joint_state=joints(t))
    assert core.skeletons.sources == tuple(sorted(CAMS))
    assert not out.stop, out.reason


def test_an_invalid_message_from_one_source_stops_until_it_sends_a_valid_one() -> None:
    core = SafetyCore(CONFIG, ROBOT, CAMS)
    t = _both_fresh(core, 300) + 10 * MS
    bad = Skeletons(stamp_ns=t, frame_id="camera", people=(person(3.0),), source=CAMS[1])
    core.step(t, skeletons=bad)
    out = core.step(t, joint_state=joints(t))
    assert out.stop and "frame_id 'camera'" in out.reason and "skeleton_cam1" in out.reason
    # A late valid message from that source (older than the bad one) does not clear it.
    core.step(t, skeletons=seen(t - 5 * MS, CAMS[1], person(3.0)))
    assert core.step(t + MS, joint_state=joints(t + MS)).stop


def test_a_person_only_one_camera_sees_limits_the_robot() -> None:
    """The nearest person is the one cam1 sees; cam0's (newer) message must not hide them."""
    near, far = 1.5, 4.0
    alone = SafetyCore(CONFIG, ROBOT)
    both = SafetyCore(CONFIG, ROBOT, CAMS)
    for k in range(600):
        t = T0 + k * 10 * MS
        if k % 3 == 0:
            alone.step(t, skeletons=seen(t, CAMS[1], person(near)))
            both.step(t, skeletons=seen(t, CAMS[1], person(near)))
            both.step(t + MS, skeletons=seen(t + MS, CAMS[0], person(far)))
        a = alone.step(t + 2 * MS, joint_state=joints(t + 2 * MS))
        b = both.step(t + 2 * MS, joint_state=joints(t + 2 * MS))
        assert b.scale <= a.scale + 1e-12
    assert a.scale < 1.0 and b.separation_m == pytest.approx(a.separation_m)
    assert b.limiting_pair is not None and "(skeleton_cam1)" in b.reason


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.tuples(st.floats(0.5, 4.0), st.floats(-1.5, 1.5)), min_size=1, max_size=4),
    st.integers(0, 3),
)
def test_merged_sources_are_the_union_of_their_capsules(
    spots: list[tuple[float, float]], split: int
) -> None:
    people = [person(x, y, track_id=i + 1) for i, (x, y) in enumerate(spots)]
    split = min(split, len(people))
    parts = [people[:split], people[split:]]
    bodies = [
        capsules_from_skeletons(seen(T0, CAMS[i], *p), CONFIG.ssm) for i, p in enumerate(parts)
    ]
    merged = merge_bodies(bodies)
    whole = capsules_from_skeletons(seen(T0, "", *people), CONFIG.ssm)
    np.testing.assert_array_equal(merged.p0, whole.p0)
    np.testing.assert_array_equal(merged.p1, whole.p1)
    np.testing.assert_array_equal(merged.joint_a, whole.joint_a)
    np.testing.assert_array_equal(merged.joint_b, whole.joint_b)
    np.testing.assert_array_equal(merged.covariance_m2, whole.covariance_m2)
    np.testing.assert_array_equal(merged.velocity_known, whole.velocity_known)
    assert merged.track_ids == whole.track_ids and merged.names == whole.names


def test_sources_listed_twice_are_refused() -> None:
    with pytest.raises(ValueError, match="twice"):
        SkeletonSources(CONFIG, ("a", "a"))
    with pytest.raises(ValueError, match="twice"):
        SupervisorSettings(skeleton_sources=("a", "a"))


def test_supervisor_core_passes_its_sources_on() -> None:
    core = SupervisorCore(CONFIG, ROBOT, CAMS)
    core.on_joint_state(joints(T0), T0)
    out = core.on_skeletons(seen(T0, CAMS[0], person(3.0)), T0 + MS)
    assert out.stop and "no skeletons from 'skeleton_cam1' yet" in out.reason
    status, detail = core.status()
    assert status == "degraded" and "skeleton_cam1" in detail
