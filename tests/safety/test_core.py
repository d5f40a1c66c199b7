"""SafetyCore: fail-closed inputs, hysteresis, bounded rise, the message it publishes,
and monotonicity in the person's distance and speed (hypothesis)."""

from __future__ import annotations

import itertools

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus import Codec
from bus.messages import JointState, Person, SkeletonJoint, Skeletons, SpeedOverride
from configs import CONFIGS_DIR
from kinematics import load_robot_config
from kinematics.body import standing_pose
from safety import HysteresisConfig, SafetyConfig, SafetyCore, load_safety_config

ROBOT = load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml")
CONFIG = load_safety_config(CONFIGS_DIR / "safety.toml")
NAMES = tuple(j.name for j in ROBOT.joints)
Q = (0.0, 0.2, -0.1, 0.0, -0.5, 0.0)
T0 = 1_700_000_000_000_000_000
MS = 1_000_000


def person(x_m: float, vx_m_s: float = 0.0, track_id: int = 1) -> Person:
    return Person(
        track_id=track_id,
        joints=tuple(
            SkeletonJoint(
                name=n,  # type: ignore[arg-type]
                position_m=(float(p[0] + x_m), float(p[1]), float(p[2])),
                velocity_m_s=(vx_m_s, 0.0, 0.0),
                covariance_m2=(1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 1e-4),
            )
            for n, p in standing_pose().items()
        ),
    )


def skeletons(t_ns: int, *people: Person) -> Skeletons:
    return Skeletons(stamp_ns=t_ns, frame_id="base", people=people)


def joints(t_ns: int, qd: tuple[float, ...] = (0.3, 0.2, 0.1, 0.0, 0.0, 0.0)) -> JointState:
    return JointState(stamp_ns=t_ns, names=NAMES, position_rad=Q, velocity_rad_s=qd)


def run(core: SafetyCore, x_m: float, steps: int, start_ns: int = T0, period_ms: int = 10):
    out = None
    for k in range(steps):
        t = start_ns + k * period_ms * MS
        out = core.step(t, skeletons=skeletons(t, person(x_m)), joint_state=joints(t))
    assert out is not None
    return out


def test_no_input_at_start_is_a_stop() -> None:
    core = SafetyCore(CONFIG, ROBOT)
    out = core.step(T0)
    assert out.stop and out.scale == 0.0
    assert "no skeletons yet" in out.reason and "no joint_state yet" in out.reason
    out = core.step(T0 + MS, joint_state=joints(T0 + MS))
    assert out.stop and "no skeletons yet" in out.reason


def test_a_clear_cell_resumes_after_the_hold_at_a_bounded_rate() -> None:
    core = SafetyCore(CONFIG, ROBOT)
    h = CONFIG.hysteresis
    scales = []
    for k in range(400):
        t = T0 + k * 10 * MS
        scales.append(core.step(t, skeletons=skeletons(t), joint_state=joints(t)).scale)
    assert max(scales[: int(h.resume_hold_s / 0.01)]) == 0.0  # held
    assert scales[-1] == 1.0
    rises = np.diff(scales)
    # the first step jumps to min_override (never creeping below it), then the rate
    first = int(np.flatnonzero(rises > 0)[0])
    assert scales[first + 1] == pytest.approx(max(h.min_override, h.max_rise_per_s * 0.01))
    assert rises[first + 1 :].max() <= h.max_rise_per_s * 0.01 + 1e-12
    positive = np.asarray(scales)[np.asarray(scales) > 0]
    assert positive.min() >= h.min_override


def test_a_target_below_min_override_is_a_stop_not_a_creep() -> None:
    """A creeping robot still owes S_p; below ``min_override`` the core stops it, and
    no published override lies in (0, min_override)."""
    floor = CONFIG.hysteresis.min_override
    assert floor > 0
    core = SafetyCore(CONFIG, ROBOT)
    run(core, 2.0, 300)
    seen = []
    for k in range(900):  # walking in from 2.0 m to 0.2 m
        t = T0 + (300 + k) * 10 * MS
        out = core.step(t, skeletons=skeletons(t, person(2.0 - 0.002 * k)), joint_state=joints(t))
        seen.append((out.reason, out.scale, out.stop))
    assert not [s for _, s, _ in seen if 0.0 < s < floor]
    creeping = [stop for reason, _, stop in seen if "below min_override" in reason]
    assert creeping and all(creeping)


@pytest.mark.parametrize("stream", ["skeletons", "joint_state"])
def test_a_stale_input_stops_within_one_cycle(stream: str) -> None:
    core = SafetyCore(CONFIG, ROBOT)
    out = run(core, 3.0, 300)
    assert out.scale > 0.0 and not out.stop
    deadline_s = (
        CONFIG.freshness.skeletons_max_age_s
        if stream == "skeletons"
        else CONFIG.freshness.joint_state_max_age_s
    )
    last = T0 + 299 * 10 * MS
    # The other stream stays fresh; this one stops arriving.
    t = last
    while True:
        t += 10 * MS
        fresh = (
            {"joint_state": joints(t)}
            if stream == "skeletons"
            else {"skeletons": skeletons(t, person(3.0))}
        )
        out = core.step(t, **fresh)  # type: ignore[arg-type]
        age_s = (t - last) / 1e9
        if age_s > deadline_s + 1e-9:
            assert out.stop and out.scale == 0.0 and f"{stream} stale" in out.reason
            break
        assert not out.stop


def test_a_late_message_does_not_refresh_a_stale_stream() -> None:
    core = SafetyCore(CONFIG, ROBOT)
    run(core, 3.0, 300)
    t = T0 + 299 * 10 * MS + 500 * MS
    old = T0 + 100 * 10 * MS
    out = core.step(t, skeletons=skeletons(old, person(3.0)), joint_state=joints(t))
    assert out.stop and "skeletons stale" in out.reason


def _nan_joint_state(t_ns: int) -> JointState:
    js = joints(t_ns)
    msgspec.structs.force_setattr(js, "position_rad", (float("nan"),) * 6)
    return js


def _nan_skeletons(t_ns: int) -> Skeletons:
    sk = skeletons(t_ns, person(3.0))
    j = sk.people[0].joints[0]
    msgspec.structs.force_setattr(j, "position_m", (float("nan"), 0.0, 0.0))
    return sk


def _lost_skeletons(t_ns: int) -> Skeletons:
    # A tracker coasting on a prediction: every joint's confidence has decayed.
    p = person(3.0)
    joints = tuple(msgspec.structs.replace(j, confidence=0.005) for j in p.joints)
    return skeletons(t_ns, msgspec.structs.replace(p, joints=joints))


@pytest.mark.parametrize(
    ("case", "make"),
    [
        ("NaN joint position", lambda t: {"joint_state": _nan_joint_state(t)}),
        ("a lost person", lambda t: {"skeletons": _lost_skeletons(t)}),
        ("NaN skeleton joint", lambda t: {"skeletons": _nan_skeletons(t)}),
        (
            "skeletons in the wrong frame",
            lambda t: {"skeletons": Skeletons(stamp_ns=t, frame_id="camera", people=())},
        ),
        (
            "unknown joints",
            lambda t: {"joint_state": JointState(stamp_ns=t, names=("a",), position_rad=(0.0,))},
        ),
        (
            "joints outside their limits",
            lambda t: {
                "joint_state": JointState(stamp_ns=t, names=NAMES, position_rad=(4.0, *Q[1:]))
            },
        ),
        ("a stamp from the future", lambda t: {"joint_state": joints(t + 500 * MS)}),
    ],
)
def test_invalid_input_stops_at_once_and_a_valid_one_recovers(case: str, make) -> None:
    core = SafetyCore(CONFIG, ROBOT)
    out = run(core, 3.0, 300)
    assert not out.stop, case
    t = T0 + 300 * 10 * MS
    inputs = {"skeletons": skeletons(t, person(3.0)), "joint_state": joints(t)}
    inputs.update(make(t))
    out = core.step(t, **inputs)
    assert out.stop and out.scale == 0.0, case
    assert core.status.faults, case
    if case != "a stamp from the future":
        t2 = t + 10 * MS
        out = core.step(t2, skeletons=skeletons(t2, person(3.0)), joint_state=joints(t2))
        assert not core.status.faults, case


def test_tick_time_going_back_stops() -> None:
    core = SafetyCore(CONFIG, ROBOT)
    run(core, 3.0, 300)
    t = T0 + 290 * 10 * MS
    out = core.step(t, skeletons=skeletons(t, person(3.0)), joint_state=joints(t))
    assert out.stop and "went back" in out.reason


def test_too_close_is_a_protective_stop_with_the_limiting_pair() -> None:
    core = SafetyCore(CONFIG, ROBOT)
    out = run(core, 0.35, 50)
    assert out.stop and out.scale == 0.0 and "protective stop" in out.reason
    assert out.limiting_pair is not None and out.limiting_pair.track_id == 1
    assert out.terms is not None and out.separation_m is not None


def test_the_published_override_round_trips_with_its_terms() -> None:
    core = SafetyCore(CONFIG, ROBOT)
    out = run(core, 1.8, 400)
    assert 0.0 < out.scale < 1.0
    assert out.terms is not None and out.limiting_pair is not None
    assert out.protective_distance_m == pytest.approx(out.terms.total_m)
    codec = Codec()
    back = codec.decode(codec.encode(out), SpeedOverride)
    assert back == out


def test_hysteresis_prevents_chatter_around_the_stop_distance() -> None:
    config = msgspec.structs.replace(
        CONFIG, mode="zones", hysteresis=HysteresisConfig(resume_margin_m=0.05, resume_hold_s=0.5)
    )
    core = SafetyCore(config, ROBOT)
    # Find the offset at which the closest capsule is at the stop distance.
    probe = SafetyCore(config, ROBOT)
    run(probe, 1.0, 1)
    assert probe.status.pairs is not None
    at_stop = 1.0 - probe.status.pairs.min_separation_m + config.zones.stop_distance_m
    rng = np.random.default_rng(0)
    stops = []
    for k in range(1000):  # 10 s of a person swaying 2 cm around the stop distance
        t = T0 + k * 10 * MS
        x = at_stop + 0.02 * np.sin(2 * np.pi * 1.5 * k * 0.01) + rng.normal(scale=0.003)
        stops.append(core.step(t, skeletons=skeletons(t, person(x)), joint_state=joints(t)).stop)
    transitions = int(np.sum(np.diff(np.array(stops, dtype=int)) != 0))
    assert transitions <= 2  # stops once (and it was stopped from the start)


@settings(max_examples=40, deadline=None)
@given(st.floats(1.0, 3.0), st.floats(-1.0, 1.0).filter(lambda v: v != 0.0), st.floats(0.0, 1.5))
def test_core_target_never_rises_when_a_person_moves_faster_toward_the_robot(
    x_m: float, vx_m_s: float, faster_m_s: float
) -> None:
    # The person stands wholly in front of the arm (+x), so every pair's separation
    # direction points along +x and a more negative vx is faster toward the robot.
    # "Closer" is tested per pair (tests/safety/test_separation.py): for a whole cell
    # it is no theorem, as a step closer can change the separation direction to one
    # in which the robot is slower (docs/safety.md). A zero velocity means "not
    # estimated" (the standard's 1.6 m/s), so the base speed is never exactly zero.
    def target(vx: float) -> float:
        core = SafetyCore(CONFIG, ROBOT)
        core.step(T0, skeletons=skeletons(T0, person(x_m, vx)), joint_state=joints(T0))
        return core.status.target

    assert target(vx_m_s - faster_m_s) <= target(vx_m_s) + 1e-12


def test_the_default_config_is_consistent() -> None:
    SafetyCore(SafetyConfig(), ROBOT)  # defaults pass the cross-field checks


@settings(max_examples=30, deadline=None)
@given(st.floats(1.0, 3.0), st.floats(-1.0, -0.05), st.integers(0, 90))
def test_an_older_skeleton_never_allows_more_speed(x_m: float, vx_m_s: float, age_ms: int) -> None:
    # The tracked speed is raised by human_accel_m_s2 x (age + T_r): the same person seen
    # in an older frame may have sped up since, so the target can only fall with age.
    assert CONFIG.ssm.human_accel_m_s2 > 0

    def target(age: int) -> float:
        core = SafetyCore(CONFIG, ROBOT)
        t = T0 + age * MS
        core.step(t, skeletons=skeletons(T0, person(x_m, vx_m_s)), joint_state=joints(t))
        return core.status.target

    assert target(age_ms + 5) <= target(age_ms) + 1e-12


def test_a_frame_age_reaction_time_grows_with_the_frame_age() -> None:
    """``reaction_time_source = "frame_age"``: T_r is the frame's age plus the rest, so an
    older frame never allows more speed than a fresh one at the same place."""
    ssm = msgspec.structs.replace(CONFIG.ssm, reaction_time_source="frame_age")
    cfg = msgspec.structs.replace(CONFIG, ssm=ssm)
    scales = []
    for age_ms in (0, 30, 60, 90):
        core = SafetyCore(cfg, ROBOT)
        out = None
        for k in range(300):
            t = T0 + k * 10 * MS
            frame = skeletons(t - age_ms * MS, person(1.6))
            out = core.step(t, skeletons=frame, joint_state=joints(t))
        assert out is not None and out.terms is not None
        assert out.terms.t_r_s == pytest.approx(age_ms / 1000 + ssm.reaction_after_frame_s)
        scales.append(out.scale)
    assert all(b <= a for a, b in itertools.pairwise(scales)), scales
    assert scales[-1] < scales[0]
