"""The scene as recorded samples: what the recorder (and ``hricell scene``) writes
beside each recorded sample the scene draws from."""

from __future__ import annotations

from foxglove.messages import FrameTransforms, SceneUpdate

from bus import Codec, RawSample
from bus.errors import DecodeError
from bus.keys import stream_of
from scene.core import SceneCore

__all__ = ["SCENE_SCHEMAS", "SceneSamples", "scene_schemas"]

#: What each scene stream's samples are.
SCENE_SCHEMAS = {
    "scene/transforms": "foxglove.FrameTransforms",
    "scene/entities": "foxglove.SceneUpdate",
    "scene/truth": "foxglove.SceneUpdate",
}

#: The cell streams the scene is drawn from.
DRAWN_FROM = frozenset(
    {
        "robot/joint_state",
        "human/skeletons",
        "sim/truth/skeletons",
        "safety/speed_override",
        "ar/parts",
        "ar/real_parts",
    }
)


def scene_schemas() -> dict[str, bytes]:
    """Each scene schema's binary FileDescriptorSet, from foxglove-sdk."""
    out = {}
    for cls in (FrameTransforms, SceneUpdate):
        schema = cls.get_schema()
        out[schema.name] = bytes(schema.data)
    return out


class SceneSamples:
    """Turns recorded samples into the scene's samples.

    Args:
        core: The scene core.

    Attributes:
        added: Scene samples made, per scene stream.
        undecodable: Samples of a drawn stream that did not decode (not drawn).
    """

    def __init__(self, core: SceneCore) -> None:
        self.core = core
        self.codec = Codec()
        self.added = dict.fromkeys(SCENE_SCHEMAS, 0)
        self.undecodable = 0

    def after(self, sample: RawSample) -> list[RawSample]:
        """The scene samples ``sample`` makes, at its log time (``received_ns``)."""
        parts = sample.key.split("/", 2)
        if len(parts) < 3 or parts[2] not in DRAWN_FROM:
            return []
        spec = stream_of(sample.key)
        if spec is None:
            return []
        try:
            msg = self.codec.decode(sample.payload, spec.msg_type, sample.encoding)
        except (DecodeError, ValueError):
            self.undecodable += 1
            return []
        prefix = f"{parts[0]}/{parts[1]}/"
        out = []
        for s in self.core.step(parts[2], msg):
            enc = f"application/protobuf;{SCENE_SCHEMAS[s.stream]}"
            out.append(RawSample(prefix + s.stream, bytes(s.msg.encode()), enc, sample.received_ns))
            self.added[s.stream] += 1
        return out
