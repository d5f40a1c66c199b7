"""The AR overlay node on the in-memory bus: a take -> carry -> place sequence from
gesture and skeleton messages, the overlay image and the real parts from simulated
camera frames, commands, and placed parts kept across a restart."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from ar_overlay.real_parts import RealPartDetector
from bus import InMemoryBus
from bus.messages import (
    ArCommand,
    ArEvent,
    ArParts,
    CompressedImage,
    GestureEvent,
    JointState,
    Person,
    RealParts,
    SkeletonJoint,
    Skeletons,
    TruthPoints,
)
from configs import CONFIGS_DIR
from sensors.camera_frames import depth_m
from services.ar_overlay import ArOverlaySettings
from services.ar_overlay.node import ArOverlayNode
from services.runtime import ServiceContext
from sim.controller import ControllerSettings
from sim.engine import CellSim
from sim.run import run
from sim.scene import CameraSpec, SimSettings

NAMES = tuple(f"j{i}" for i in range(1, 7))
CAM = CameraSpec(name="c", look_from_m=(1.6, 0.9, 1.4), look_at_m=(0.45, 0.0, 0.2))


@pytest.fixture(scope="module")
def frames() -> list[tuple[str, object]]:
    settings = SimSettings(
        cameras=(CAM,), cycle=False, controller=ControllerSettings(require_override=False)
    )
    return [(o.stream, o.msg) for o in run(CellSim(settings, CONFIGS_DIR), 0.4) or []]


def _node(
    tmp_path: Path, bus: InMemoryBus, settings: ArOverlaySettings | None = None
) -> ArOverlayNode:
    ctx = ServiceContext(
        cell_id="t",
        instance="ar",
        kind="ar_overlay",
        host="h",
        settings=settings or ArOverlaySettings(camera=CAM, session_file="session.json"),
        config_dir=tmp_path,
    )
    (tmp_path / "robots").mkdir(exist_ok=True)
    robot = (CONFIGS_DIR / "robots/lrmate200ib_opw.toml").read_text()
    (tmp_path / "robots/lrmate200ib_opw.toml").write_text(robot)
    return ArOverlayNode(ctx, bus)


def _person(t: int, hand: tuple[float, float, float]) -> Skeletons:
    elbow = (hand[0] + 0.15, hand[1] + 0.1, hand[2] + 0.2)
    joints = (
        SkeletonJoint(name="hand_right", position_m=hand),
        SkeletonJoint(name="elbow_right", position_m=elbow),
    )
    return Skeletons(stamp_ns=t, frame_id="base", people=(Person(track_id=4, joints=joints),))


def _gesture(t: int, kind: str, hand: tuple[float, float, float]) -> GestureEvent:
    return GestureEvent(
        stamp_ns=t,
        frame_id="base",
        track_id=4,
        gesture=kind,
        hand="right",
        position_m=hand,  # type: ignore[arg-type]
    )


def _feed(node: ArOverlayNode, bus: InMemoryBus, stream: str, msg: object) -> list:  # type: ignore[type-arg]
    return list(node.on_message(bus.key(stream), msg))  # type: ignore[arg-type]


def test_take_carry_place_through_the_node(tmp_path: Path, frames) -> None:  # type: ignore[no-untyped-def]
    bus = InMemoryBus("t")
    settings = ArOverlaySettings(camera=CAM, session_file="session.json", real_parts_period_s=0.1)
    node = _node(tmp_path, bus, settings)
    js = next(m for s, m in frames if s == "robot/joint_state")
    _feed(node, bus, "robot/joint_state", js)
    hand = (0.75, 0.45, 0.5)
    _feed(node, bus, "human/skeletons", _person(1, hand))
    out = _feed(node, bus, "human/gestures", _gesture(2, "take", hand))
    events = [m for _, m in out if isinstance(m, ArEvent)]
    assert [e.kind for e in events] == ["created"]
    # Carry it over the fixture area of the table, then place it.
    for k in range(1, 11):
        h = (hand[0] - 0.02 * k, hand[1] - 0.06 * k, hand[2] - 0.018 * k)
        out = _feed(node, bus, "human/skeletons", _person(2 + k * 33_000_000, h))
    parts = [m for _, m in out if isinstance(m, ArParts)]
    out = _feed(node, bus, "human/gestures", _gesture(400_000_000, "place", h))
    events = [m for _, m in out if isinstance(m, ArEvent)]
    assert events[0].kind == "placed", events
    parts = [m for _, m in out if isinstance(m, ArParts)]
    assert len(parts[-1].parts) == 1 and parts[-1].parts[0].state == "placed"
    # The overlay image: published, JPEG, with the part drawn (its orange in the picture).
    seen_real = 0
    for stream, msg in frames:
        if stream == "robot/joint_state":
            _feed(node, bus, stream, msg)
        if stream in ("camera/c/depth", "camera/c/rgb"):
            out = _feed(node, bus, stream, msg)
            jpegs = [m for _, m in out if isinstance(m, CompressedImage)]
            real = [m for _, m in out if isinstance(m, RealParts)]
            if real:
                seen_real += 1
                # the cell's two real parts, and its fixture (not one of the session's
                # fixed boxes here: an object on the table)
                assert len(real[0].parts) == 3, real[0].parts
            if jpegs:
                image = cv2.imdecode(np.frombuffer(jpegs[0].data, np.uint8), cv2.IMREAD_COLOR)
                orange = (image[..., 2] > 200) & (image[..., 1] > 90) & (image[..., 1] < 170)
                orange &= image[..., 0] < 80
                assert orange.sum() > 50
    assert node.overlays >= 1 and seen_real >= 1
    # Kept across a restart.
    again = _node(tmp_path, InMemoryBus("t"))
    assert [p.part_id for p in again.session.placed()] == [1]


def test_commands_and_bad_input(tmp_path: Path) -> None:
    bus = InMemoryBus("t")
    node = _node(tmp_path, bus)
    out = _feed(node, bus, "ar/command", ArCommand(stamp_ns=1, action="remove", part_id=9))
    assert out[0][1].kind == "rejected" and "no part 9" in out[0][1].reason
    bad = GestureEvent(
        stamp_ns=2, frame_id="kinect", track_id=1, gesture="take", hand="left", position_m=(0, 0, 1)
    )
    out = _feed(node, bus, "human/gestures", bad)
    assert out[0][1].kind == "rejected" and "frame 'kinect'" in out[0][1].reason
    _feed(node, bus, "human/gestures", _gesture(3, "take", (0.5, 0.5, 1.0)))
    out = _feed(node, bus, "ar/command", ArCommand(stamp_ns=4, action="list"))
    assert len(out[0][1].parts) == 1
    out = _feed(node, bus, "ar/command", ArCommand(stamp_ns=5, action="reset"))
    assert [m.kind for _, m in out if isinstance(m, ArEvent)] == ["reset"]
    # A joint state that is no configuration of the arm is refused and counted; the
    # arm stays where it was last seen.
    good = JointState(stamp_ns=6, frame_id="base", names=NAMES, position_rad=(0.0,) * 6)
    _feed(node, bus, "robot/joint_state", good)
    huge = JointState(stamp_ns=7, frame_id="base", names=NAMES, position_rad=(1e300,) * 6)
    assert _feed(node, bus, "robot/joint_state", huge) == []
    assert bus.rejects.counts() == {bus.key("robot/joint_state"): 1}
    assert node._joints.at(7) is not None and node._joints.newest()[0] == 6  # type: ignore[index]
    # A broken session file stops the service at start, naming the file.
    (tmp_path / "session.json").write_text("{")
    with pytest.raises(ValueError, match=r"session\.json: not JSON"):
        _node(tmp_path, InMemoryBus("t"))


TABLE_CAM = CameraSpec(
    name="table", look_from_m=(-0.35, 0.9, 1.35), look_at_m=(0.45, -0.05, 0.1), fps=15.0
)


def _near_a_true_part(p: object, truth: TruthPoints) -> bool:
    pos = np.asarray(p.position_m)  # type: ignore[attr-defined]
    if abs(pos[0] - 0.45) < 0.07 and abs(pos[1] + 0.25) < 0.07:
        return True  # over the fixture: the fixture and the stack on it
    return min(float(np.linalg.norm(pos - np.asarray(t))) for t in truth.positions_m) < 0.03


def test_the_moving_arm_is_no_part(tmp_path: Path) -> None:
    """While the arm picks and places over the table, the table camera's frames, each
    handled after 60 ms of newer joint states (a frame's latency), yield only the
    real parts: the arm is left out where it was at the frame's stamp, its markers
    too, and slivers are no parts. The same frames searched with the newest joints and
    no footprint bound do find phantoms (what the demo's program once went for)."""
    settings = SimSettings(
        cameras=(TABLE_CAM,), controller=ControllerSettings(require_override=False)
    )
    outs = [(o.stream, o.msg) for o in run(CellSim(settings, CONFIGS_DIR), 3.0) or []]
    node = _node(
        tmp_path,
        bus := InMemoryBus("t"),
        ArOverlaySettings(camera=TABLE_CAM, real_parts_period_s=0.01),
    )
    joints = [m for s, m in outs if s == "robot/joint_state"]
    truths = [m for s, m in outs if s == "sim/truth/parts"]
    arm, detector = node.arm, node.detector
    assert detector is not None
    naive = RealPartDetector(
        TABLE_CAM.depth, TABLE_CAM.base_T_depth(), detector.table, min_footprint_m=0.0
    )
    fed, searched, phantoms, naive_phantoms = 0, 0, [], 0
    for stream, msg in outs:
        if stream != "camera/table/depth":
            continue
        while fed < len(joints) and joints[fed].stamp_ns <= msg.stamp_ns + 60_000_000:
            _feed(node, bus, "robot/joint_state", joints[fed])
            fed += 1
        truth = min(truths, key=lambda t: abs(t.stamp_ns - msg.stamp_ns))
        real = [m for _, m in _feed(node, bus, stream, msg) if isinstance(m, RealParts)]
        if not real:
            continue  # within a period of the clock's start
        searched += 1
        phantoms += [p.position_m for p in real[0].parts if not _near_a_true_part(p, truth)]
        caps = arm.place(np.asarray(joints[fed - 1].position_rad))
        found = naive.detect(depth_m(msg), caps.p0, caps.p1, caps.radius)
        naive_phantoms += any(not _near_a_true_part(p, truth) for p in found)
    assert searched >= 40 and node.real_parts_without_joints == 0
    assert naive_phantoms >= 5, naive_phantoms  # the scene does put the arm among the parts
    assert phantoms == [], phantoms
