"""Checks of a recording's scene channels, with Foxglove's own protobuf classes
(foxglove-schemas-protobuf): every ``foxglove.*`` protobuf message decodes, every frame
a scene entity, a point cloud or a camera stream names reaches ``base`` through the
recorded transforms, and a person's capsules are the bones of the skeleton message
they came from."""

from __future__ import annotations

from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage as FoxgloveJpeg
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage as FoxgloveRawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from bus import Codec
from bus.keys import stream_of
from bus.mcap_reader import RecordingReader
from bus.messages import CameraInfo, CompressedImage, RawImage, Skeletons
from kinematics.body import body_capsules

CLASSES: dict[str, Any] = {
    "foxglove.FrameTransforms": FrameTransforms,
    "foxglove.SceneUpdate": SceneUpdate,
    "foxglove.PointCloud": PointCloud,
    "foxglove.RawImage": FoxgloveRawImage,
    "foxglove.CameraCalibration": CameraCalibration,
    "foxglove.CompressedImage": FoxgloveJpeg,
}


#: Foxglove messages with a frame of their own (not scene entities).
_FRAMED = (
    "foxglove.PointCloud",
    "foxglove.RawImage",
    "foxglove.CameraCalibration",
    "foxglove.CompressedImage",
)


def check_scene(path: Path) -> Counter[str]:
    """Check ``path``'s scene channels; the number of scene messages per schema."""
    codec = Codec()
    edges: dict[str, str] = {}
    used: set[str] = set()
    count: Counter[str] = Counter()
    people: dict[tuple[int, int], list[tuple[Any, Any, float]]] = {}
    drawn: dict[tuple[int, int], Any] = defaultdict(list)
    for m in RecordingReader(path).messages():
        if m.schema in CLASSES and m.encoding.startswith("application/protobuf"):
            msg = CLASSES[m.schema].FromString(m.data)  # raises if not the schema's bytes
            count[m.schema] += 1
            if m.schema == "foxglove.FrameTransforms":
                for t in msg.transforms:
                    assert t.parent_frame_id and t.child_frame_id != t.parent_frame_id
                    edges[t.child_frame_id] = t.parent_frame_id
            elif m.schema in _FRAMED:
                assert msg.frame_id
                used.add(msg.frame_id)
            else:
                for e in msg.entities:
                    assert e.frame_id and e.id
                    used.add(e.frame_id)
                    if e.id.startswith("people/"):
                        key = (
                            int(e.id.split("/")[1]),
                            e.timestamp.seconds * 10**9 + e.timestamp.nanos,
                        )
                        drawn[key] = e
            continue
        spec = stream_of(m.key)
        if spec is None:
            continue
        if spec.msg_type in (RawImage, CompressedImage, CameraInfo):
            used.add(codec.decode(m.data, spec.msg_type, m.encoding).frame_id)
        elif spec.msg_type is Skeletons and m.key.endswith("/human/skeletons"):
            sk = codec.decode(m.data, Skeletons, m.encoding)
            for p in sk.people:
                joints = {str(j.name): np.asarray(j.position_m) for j in p.joints}
                people[(p.track_id, sk.stamp_ns)] = [
                    (a, b, r) for _, a, b, r in body_capsules(joints)
                ]
    for frame in used:
        seen, f = set(), frame
        while f != "base":
            assert f in edges and f not in seen, f"frame {frame!r} does not reach base ({f!r})"
            seen.add(f)
            f = edges[f]
    assert people, "no person in the recording to compare"
    matched = 0
    for key, caps in people.items():
        e = drawn.get(key)
        if e is None:
            continue
        ends = [
            np.array([s.pose.position.x, s.pose.position.y, s.pose.position.z]) for s in e.spheres
        ]
        want = [p for a, b, _r in caps for p in (a, b)]
        assert len(ends) == len(want)
        assert np.allclose(ends, want, atol=1e-9)
        assert [s.size.x for s in e.spheres[::2]] == [2 * r for *_, r in caps]
        matched += 1
    assert matched == len(people), f"{matched} of {len(people)} skeleton messages drawn"
    return count
