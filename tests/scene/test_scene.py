"""The 3D scene of a recording (``hricell scene``, scene/): a recording made of each
stream the scene draws gets Foxglove's transforms and scene updates, which Foxglove's own
classes decode, whose frames reach ``base``, whose people are their skeletons; parts
that go are deleted; the copy leaves every recorded message as it was."""

from __future__ import annotations

import functools
import subprocess
import sys
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from hypothesis import given, settings
from hypothesis import strategies as st

from bus import Codec, RawSample, encoding_for
from bus.keys import stream_of
from bus.mcap_reader import RecordingReader
from bus.mcap_writer import McapRecorder
from bus.messages import (
    ArPart,
    ArParts,
    CameraInfo,
    FoxgloveTime,
    JointState,
    Message,
    SpeedOverride,
)

from ..conftest import REPO_ROOT, wait_until
from ..faults.fuzz_seeds import JOINTS, person
from .scene_checks import check_scene

CELL = """
[cell]
id = "sc"

[[hosts]]
name = "a"
services = ["skeleton"]

[services.skeleton]
robot = "{robot}"

[services.skeleton.camera]
name = "front"
look_from_m = [-0.8, 0.0, 1.6]
look_at_m = [2.0, 0.0, 0.9]
"""


def _recording(path: Path) -> list[RawSample]:
    codec = Codec()
    samples: list[RawSample] = []

    def add(stream: str, msg: Message, t: int) -> None:
        samples.append(
            RawSample(f"hricell/sc/{stream}", codec.encode(msg), encoding_for(type(msg)), t)
        )

    t0 = 1_700_000_000_000_000_000
    for i in range(20):
        t = t0 + i * 33_000_000
        q = (0.1 * i / 20, 0.2, -0.1, 0.0, -1.2, 0.0)
        add(
            "robot/joint_state",
            JointState(stamp_ns=t, frame_id="base", names=JOINTS, position_rad=q),
            t,
        )
        add("human/skeletons", person(t, 1.5 - 0.02 * i), t)
        add("sim/truth/skeletons", person(t, 1.5 - 0.02 * i), t)
        add(
            "safety/speed_override",
            SpeedOverride(stamp_ns=t, scale=0.5, stop=False, seq=i, protective_distance_m=0.3),
            t,
        )
        add(
            "camera/front/camera_info",
            CameraInfo(stamp_ns=t, frame_id="front_depth", timestamp=FoxgloveTime.from_ns(t),
                       width=640, height=480, K=(500.0, 0, 320, 0, 500.0, 240, 0, 0, 1)),
            t,
        )  # fmt: skip
        parts = tuple(
            ArPart(part_id=k, part="bracket", state="placed", position_m=(0.4, 0.1 * k, 0.1),
                   quaternion_xyzw=(0.0, 0.0, 0.0, 1.0), size_m=(0.06, 0.06, 0.04))
            for k in range(2 if i < 10 else 1)
        )  # fmt: skip
        add("ar/parts", ArParts(stamp_ns=t, frame_id="base", parts=parts), t)
    rec = McapRecorder(path)
    for s in samples:
        rec.write(s)
    rec.close()
    return samples


def test_a_recording_gets_its_scene_and_keeps_its_messages(tmp_path: Path) -> None:
    src, dst = tmp_path / "run.mcap", tmp_path / "scene.mcap"
    samples = _recording(src)
    robot = REPO_ROOT / "configs/robots/lrmate200ib_opw.toml"
    (tmp_path / "cell.toml").write_text(CELL.format(robot=robot))
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "scene", str(src), "--out", str(dst)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "scene/transforms" in r.stdout
    count = check_scene(dst)
    # the arm at most 30 Hz (joint states 33 ms apart: every other), the cameras once
    assert count["foxglove.FrameTransforms"] == 11 and count["foxglove.SceneUpdate"] >= 50
    kept = [m for m in RecordingReader(dst).messages() if "/scene/" not in m.key]
    assert [(m.key, m.data, m.log_time_ns) for m in kept] == [
        (s.key, s.payload, s.received_ns) for s in samples
    ]
    # the second part goes after ten frames: it is deleted, once; the robot and its
    # envelope are drawn once, each link's in its frame and locked to it (the envelope
    # does not change: the same S_p and override throughout)
    deleted, robot, envelope = [], [], []
    for m in RecordingReader(dst).messages():
        if m.key.endswith("/scene/entities"):
            u = SceneUpdate.FromString(m.data)
            deleted += [d.id for d in u.deletions]
            for e in u.entities:
                if e.id.startswith(("robot/", "envelope/")):
                    assert e.frame_locked and e.frame_id == e.id.split("/", 1)[1]
                    (robot if e.id.startswith("robot/") else envelope).append(e)
    assert deleted == ["parts/virtual/1"]
    links = {e.frame_id for e in robot}
    assert len(robot) == len(links) >= 4
    assert {e.frame_id for e in envelope} == links and len(envelope) == len(links)
    assert all(e.spheres[0].color.r == 0.5 for e in envelope)  # half speed: half way to red
    # grown by S_p (0.3 m) around the robot's own capsules
    by_frame = {e.frame_id: e for e in robot}
    for e in envelope:
        assert e.spheres[0].size.x == pytest.approx(by_frame[e.frame_id].spheres[0].size.x + 0.6)


def test_the_copy_is_refused_onto_its_own_recording(tmp_path: Path) -> None:
    src = tmp_path / "run.mcap"
    _recording(src)
    before = src.read_bytes()
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "scene", str(src), "--out", str(src)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 2 and "is the recording itself" in r.stderr
    assert src.read_bytes() == before
    assert np.frombuffer(before[:8], np.uint8).tolist() == list(b"\x89MCAP0\r\n")


def test_the_recorder_writes_the_scene_as_it_records(tmp_path: Path) -> None:
    import threading

    from bus import InMemoryBus
    from sensors.camera import CameraMount
    from services.recorder.core import RecorderSettings
    from services.recorder.node import RecorderNode
    from services.runtime import ServiceContext

    samples = _recording(tmp_path / "source.mcap")
    settings = RecorderSettings(
        out="rec.mcap",
        scene={  # type: ignore[arg-type]
            "robot": str(REPO_ROOT / "configs/robots/lrmate200ib_opw.toml"),
            "cameras": [
                CameraMount(name="front", look_from_m=(-0.8, 0.0, 1.6), look_at_m=(2.0, 0.0, 0.9))
            ],
        },
    )
    settings = msgspec.convert(msgspec.to_builtins(settings), RecorderSettings)
    bus = InMemoryBus("sc")
    ctx = ServiceContext(cell_id="sc", instance="rec", kind="recorder", host="h",
                         settings=settings, config_dir=tmp_path)  # fmt: skip
    node = RecorderNode(ctx, bus)
    stop = threading.Event()
    t = threading.Thread(target=node.run, args=(stop,))
    t.start()
    try:
        wait_until(lambda: bool(bus._subs), 10, "the recorder subscribed")
        for s in samples:
            bus.publish_raw(s.key, s.payload, s.encoding)
        # every instant drawn: its truth people (20), its people and parts (20 each), the
        # robot once (its frames)
        assert node.scene is not None
        added = node.scene.added

        def done() -> bool:
            return added["scene/truth"] == 20 and added["scene/entities"] >= 41

        wait_until(done, 10, "every instant drawn")
    finally:
        stop.set()
        t.join(10)
    count = check_scene(tmp_path / "rec.mcap")
    assert count["foxglove.SceneUpdate"] == added["scene/truth"] + added["scene/entities"] >= 61
    assert node.counts()["scene_entities_written"] > 0


@functools.cache
def _fuzzed_scene() -> Any:
    """One scene maker for every example (building the arm's model is the slow part)."""
    from scene import SceneConfig
    from sensors.camera import CameraMount

    config = SceneConfig(
        robot=str(REPO_ROOT / "configs/robots/lrmate200ib_opw.toml"),
        cameras=(CameraMount(name="front"),),
    )
    return config.samples(Path)


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_any_decodable_message_makes_a_scene_that_decodes(data: st.DataObject) -> None:
    """The scene's fuzz: bad payloads made from a valid message of each stream the scene
    is drawn from; whatever the codec accepts, the scene samples it makes decode with
    Foxglove's classes, and nothing raises (what does not decode is counted)."""
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    from scene.recording import DRAWN_FROM

    from ..faults.fuzz_payloads import bad_payloads
    from ..faults.fuzz_seeds import seed

    samples = _fuzzed_scene()
    classes = {"foxglove.FrameTransforms": FrameTransforms, "foxglove.SceneUpdate": SceneUpdate}
    t = 1_700_000_000_000_000_000
    for stream in sorted(DRAWN_FROM):
        spec = stream_of(f"hricell/c/{stream}")
        assert spec is not None
        mt = spec.msg_type
        valid = seed(mt, t, data.draw(st.floats(0.0, 6.28)))
        payloads = [Codec().encode(valid)] + [data.draw(bad_payloads(valid)).data for _ in range(5)]
        for p in payloads:
            for out in samples.after(RawSample(f"hricell/c/{stream}", p, encoding_for(mt), t)):
                classes[out.encoding.split(";")[1]].FromString(out.payload)


def test_the_docs_layout_is_the_generated_one_and_names_the_scene() -> None:
    """docs/foxglove_layout.json is what ``hricell layout --cell demo --camera front
    --depth-camera front --depth-camera table`` writes (regenerate it with that
    command), made with foxglove-sdk's layout classes."""
    import json

    from scene import cell_layout

    text = (REPO_ROOT / "docs/foxglove_layout.json").read_text()
    assert text == cell_layout("demo", ["front"], ["front", "table"])
    doc = json.loads(text)
    panels = []

    def walk(node: dict) -> None:  # type: ignore[type-arg]
        if node.get("type") == "panel":
            panels.append(node)
        for item in node.get("items", []):
            walk(item["content"])

    walk(doc["content"])
    assert {p["panelType"] for p in panels} == {"ThreeDee", "Image", "Plot"}
    three_d = next(p for p in panels if p["panelType"] == "ThreeDee")
    assert set(three_d["config"]["topics"]) == {
        "hricell/demo/scene/entities",
        "hricell/demo/scene/truth",
        "hricell/demo/camera/front/points",
        "hricell/demo/camera/table/points",
    }
