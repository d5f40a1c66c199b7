"""The AR core: take -> carry -> place by gesture, refusals naming what a part would hit,
persistence, and the box geometry (separating axes against sampled points)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ar_overlay.config import ArSettings, FixedBox, PartSpec, TargetPose
from ar_overlay.geometry import Box, box_box_overlap, box_capsule_distance, point_box_distance
from ar_overlay.session import ArSession
from configs import CONFIGS_DIR
from kinematics import ArmCapsules, ArmModel, load_robot_config

TABLE = FixedBox(name="table", center_m=(0.45, 0.0, 0.05), size_m=(0.5, 0.9, 0.1))
SETTINGS = ArSettings(
    parts=(
        PartSpec(
            name="bracket",
            size_m=(0.06, 0.06, 0.04),
            target=TargetPose(position_m=(0.48, 0.18, 0.13)),
        ),
        PartSpec(name="cover", shape="cylinder", size_m=(0.05, 0.05, 0.02)),
    ),
    fixed=(TABLE,),
)  # fmt: skip


def _session_with_robot(q: np.ndarray | None = None) -> ArSession:
    arm = ArmModel.from_config(load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml"))
    caps = ArmCapsules(arm).at(np.zeros(6) if q is None else q)
    s = ArSession(SETTINGS)
    s.set_robot(caps.p0, caps.p1, caps.radius, caps.names)
    return s


def test_take_carry_place_gives_one_part_at_the_hand() -> None:
    s = _session_with_robot()
    elbow = np.array([0.75, 0.45, 0.35])
    hand = np.array([0.62, 0.3, 0.2])
    events = s.take(0, 1, "right", hand, elbow)
    assert [e.kind for e in events] == ["created"]
    assert s.take(1, 1, "right", hand, elbow) == []  # one part per hand
    # Carry: it follows the hand.
    for k in range(1, 20):
        hand_k = hand + np.array([-0.006, -0.005, -0.002]) * k
        s.hand_seen(k * 33_000_000, 1, "right", hand_k, elbow + (hand_k - hand))
    events = s.place(20 * 33_000_000, 1, "right")
    assert events[0].kind == "placed", events
    placed = s.placed()
    assert len(placed) == 1
    # Within 2 cm of where the hand put it (the centre sits hand_offset_m past the hand).
    fore = (hand - elbow) / np.linalg.norm(hand - elbow)
    expected = hand_k + fore * SETTINGS.hand_offset_m
    # Released just above the table, it is set down on the table's top.
    expected[2] = 0.1 + 0.02 + 2 * SETTINGS.clearance_m
    assert np.linalg.norm(placed[0].base_T_part[:3, 3] - expected) < 0.02
    assert "assembled" in [e.kind for e in events]  # near its target pose
    assert s.place(21 * 33_000_000, 1, "right") == []  # nothing left in the hand


def test_a_placement_into_the_robot_is_refused_naming_the_link() -> None:
    s = _session_with_robot()
    arm = ArmModel.from_config(load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml"))
    caps = ArmCapsules(arm).at(np.zeros(6))
    # A hand right at the middle of the upper arm capsule.
    i = caps.names.index("upper_arm")
    inside = 0.5 * (caps.p0[i] + caps.p1[i])
    s.take(0, 1, "left", inside)
    events = s.place(1, 1, "left")
    assert [e.kind for e in events] == ["refused"]
    assert "robot's upper_arm" in events[0].reason
    assert s.held_by(1, "left") is not None  # still in the hand: try elsewhere
    assert s.placed() == []


def test_parts_do_not_overlap_and_the_sequence_loops() -> None:
    s = _session_with_robot(np.array([1.5, 0.0, 0.0, 0.0, -1.5, 0.0]))
    spot = np.array([0.3, -0.3, 0.14])
    assert s.take(0, 1, "right", spot)[0].part == "bracket"
    assert s.place(1, 1, "right")[0].kind == "placed"
    assert s.take(2, 1, "right", spot + np.array([0.01, 0, 0]))[0].part == "cover"
    refused = s.place(3, 1, "right")
    assert refused[0].kind == "refused" and "part 1 (bracket)" in refused[0].reason
    s.hand_seen(4, 1, "right", spot + np.array([0.0, 0.2, 0.0]), None)
    assert s.place(5, 1, "right")[0].kind == "placed"
    assert s.take(6, 1, "right", spot)[0].part == "bracket"  # the sequence starts again


def test_a_lost_hand_drops_its_part() -> None:
    s = _session_with_robot()
    s.take(0, 1, "right", np.array([0.5, 0.3, 0.5]))
    assert s.expire(int(1e9)) == []
    dropped = s.expire(int(2.5e9))
    assert [e.kind for e in dropped] == ["dropped"] and not s.parts


def test_placed_parts_survive_a_restart_and_bad_files_are_named(tmp_path: Path) -> None:
    s = _session_with_robot(np.array([1.5, 0.0, 0.0, 0.0, -1.5, 0.0]))
    s.take(0, 1, "right", np.array([0.3, -0.3, 0.14]))
    s.place(1, 1, "right")
    s.take(2, 2, "left", np.array([0.8, 0.5, 1.0]))  # held: not kept
    saved = s.to_json()
    again = ArSession(SETTINGS)
    again.load_json(saved)
    assert [p.part_id for p in again.placed()] == [1]
    np.testing.assert_allclose(again.placed()[0].base_T_part, s.placed()[0].base_T_part)
    assert again.take(3, 1, "right", np.zeros(3))[0].part_id == 3  # ids continue
    with pytest.raises(ValueError, match=r"s\.json: not JSON"):
        again.load_json("{", "s.json")
    with pytest.raises(ValueError, match=r"s.json:placed\[0\]: 'nope'"):
        again.load_json(
            '{"schema": "hricell.ar_session/1", "placed": [{"id": 1, "part": "nope"}]}', "s.json"
        )


def _random_box(rng: np.random.Generator) -> Box:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = q, rng.uniform(-0.3, 0.3, 3)
    return Box(t, rng.uniform(0.02, 0.2, 3))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**6))
def test_separating_axes_agree_with_sampled_points(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a, b = _random_box(rng), _random_box(rng)
    # Points of b's volume: any of them inside a means overlap (a lower bound of it).
    g = np.linspace(-1, 1, 9)
    local = np.stack(np.meshgrid(g, g, g), axis=-1).reshape(-1, 3) * b.half_m
    pts = local @ b.axes.T + b.centre
    sampled = bool((point_box_distance(pts, a) == 0).any())
    sat = box_box_overlap(a, b)
    if sampled:
        assert sat
    if not sat:
        assert not sampled
    # And shrunk until it is clearly apart, SAT must say apart.
    far = Box(b.base_T_box.copy(), b.half_m)
    far.base_T_box[:3, 3] = a.centre + 2.0
    assert not box_box_overlap(a, far)


def test_box_capsule_distance() -> None:
    box = Box(np.eye(4), np.array([0.1, 0.1, 0.1]))
    assert box_capsule_distance(box, np.array([0.3, -1, 0]), np.array([0.3, 1, 0]), 0.05) == (
        pytest.approx(0.15, abs=1e-3)
    )
    assert box_capsule_distance(box, np.array([0.12, 0, 0]), np.array([0.5, 0, 0]), 0.05) < 0
