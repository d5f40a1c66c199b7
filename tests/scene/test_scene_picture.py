"""``hricell scene-picture``: a recording's scene drawn from its scene channels alone,
as Foxglove applies them (newest transform per frame, deletions, lifetimes)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from foxglove.messages import (
    Duration,
    FrameTransform,
    FrameTransforms,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    Timestamp,
    Vector3,
)
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms as PbTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate as PbUpdate

from tools.scene.picture import SceneState, scene_picture

from ..conftest import REPO_ROOT
from .test_scene import CELL, _recording


def _pb(msg: SceneUpdate | FrameTransforms) -> object:
    cls = PbUpdate if isinstance(msg, SceneUpdate) else PbTransforms
    return cls.FromString(bytes(msg.encode()))


def _entity(eid: str, t_s: int, frame: str = "base", lifetime_s: int = 0) -> SceneEntity:
    return SceneEntity(
        timestamp=Timestamp(sec=t_s, nsec=0),
        frame_id=frame,
        id=eid,
        lifetime=Duration(sec=lifetime_s, nsec=0),
    )


def test_entities_go_with_their_deletion_and_their_lifetime_and_frames_chain_to_base() -> None:
    st = SceneState()
    st.apply("t", _pb(SceneUpdate(entities=[_entity("a", 1), _entity("b", 1, lifetime_s=2)])), 0)
    st.apply("u", _pb(SceneUpdate(entities=[_entity("a", 1)])), 0)
    assert {e.id for e in st.live(2 * 10**9)} == {"a", "b"}
    assert {e.id for e in st.live(4 * 10**9)} == {"a"}  # b's 2 s ran out at 3 s
    st.apply("t", _pb(SceneUpdate(deletions=[SceneEntityDeletion(id="a")])), 0)
    assert len(st.entities) == 2 and ("t", "a") not in st.entities  # only topic t's
    st.apply(
        "u", _pb(SceneUpdate(deletions=[SceneEntityDeletion(type=SceneEntityDeletionType.All)])), 0
    )
    assert ("u", "a") not in st.entities
    link = FrameTransform(
        parent_frame_id="base",
        child_frame_id="link",
        translation=Vector3(x=1.0, y=0.0, z=0.0),
        rotation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
    )
    tool = FrameTransform(
        parent_frame_id="link",
        child_frame_id="tool",
        translation=Vector3(x=0.0, y=0.0, z=0.5),
        rotation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
    )
    st.apply("tf", _pb(FrameTransforms(transforms=[link, tool])), 0)
    assert st.base_T("tool")[:3, 3].tolist() == [1.0, 0.0, 0.5]
    assert st.base_T("elsewhere") is None


def test_the_picture_is_drawn_from_a_recordings_scene_and_follows_its_deletions(
    tmp_path: Path,
) -> None:
    src, scene = tmp_path / "run.mcap", tmp_path / "scene.mcap"
    _recording(src)  # 20 frames 33 ms apart; the second virtual part goes at frame 10
    (tmp_path / "cell.toml").write_text(
        CELL.format(robot=REPO_ROOT / "configs/robots/lrmate200ib_opw.toml")
    )

    def cli(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "tools.cli", *args],
            cwd=REPO_ROOT, capture_output=True, text=True, timeout=120,
        )  # fmt: skip

    assert cli("scene", str(src), "--out", str(scene)).returncode == 0
    early, late = tmp_path / "early.png", tmp_path / "late.png"
    r = cli("scene-picture", str(scene), "--out", str(early), "--at", "0.1")
    assert r.returncode == 0, r.stderr
    r2 = cli("scene-picture", str(scene), "--out", str(late), "--at", "0.6")
    assert r2.returncode == 0, r2.stderr
    assert early.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and early.stat().st_size > 20_000

    def entities(out: str) -> int:
        return int(out.split("s: ")[1].split(" entities")[0])

    # robot links, the envelope, the tracked and true person, the parts: one part less
    assert entities(r.stdout) - entities(r2.stdout) == 1, (r.stdout, r2.stdout)
    assert "not drawn" not in r.stdout
    # a moment before the recording: nothing but the axes
    st = scene_picture(scene, tmp_path / "p.png", -1.0)
    assert (st.entities, st.points) == (0, 0)
    # a recording without a scene says how to add one
    bare = cli("scene-picture", str(src), "--out", str(tmp_path / "x.png"))
    assert bare.returncode == 2 and "hricell scene" in bare.stderr
