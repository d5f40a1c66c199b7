"""The gestures of a recorded skeleton stream: a Kinect file (v1 MSRC-12, v2
KinectReader) or an MCAP recording's ``Skeletons`` streams, through the cell's one
detector (:class:`perception.skeleton.SkeletonGestures`), scored where labels exist.

Labels exist for MSRC-12's G1 streams (``P1_1_1_*``, "lift outstretched arms"): the
data's label files are not in ../shared/data, so *place* intervals are made from the
recorded joints (:func:`tools.bench.gesture_evaluate.lift_labels`); a *take* is never
labelled there, so every take found in them counts against precision.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bus import Codec
from bus.keys import stream_of
from bus.mcap_reader import RecordingReader
from bus.messages import GestureEvent, Skeletons
from perception.skeleton import GestureSettings, SkeletonGestures
from sensors.kinect_recordings import load_skeleton_recording
from services.skeleton_player.core import SkeletonPlayerCore, SkeletonPlayerSettings
from tools.bench.gesture_evaluate import GestureScore, lift_labels, score_events

__all__ = ["FileGestures", "find_gestures"]


@dataclass
class FileGestures:
    """What one file held.

    Attributes:
        path: The file.
        frames: Skeleton frames read (messages, for a recording).
        duration_s: From the first frame to the last.
        events: (seconds from the first frame, stream, the event), in order.
        labels: Labelled (gesture, start s, end s) intervals, if the file has labels.
        label_source: Where the labels came from ("" without).
        score: The events against the labels (None without labels).
    """

    path: str
    frames: int = 0
    duration_s: float = 0.0
    events: list[tuple[float, str, GestureEvent]] = field(default_factory=list)
    labels: list[tuple[str, float, float]] | None = None
    label_source: str = ""
    score: GestureScore | None = None

    @property
    def precision(self) -> float | None:
        return None if self.score is None else self.score.precision

    @property
    def recall(self) -> float | None:
        return None if self.score is None else self.score.recall

    def count(self, gesture: str) -> int:
        return sum(e.gesture == gesture for _t, _s, e in self.events)


def _kinect(path: Path, settings: GestureSettings) -> FileGestures:
    rec = load_skeleton_recording(path)
    player = SkeletonPlayerCore(rec, SkeletonPlayerSettings(file=str(path), gestures=settings))
    out = FileGestures(str(path), frames=len(player), duration_s=float(rec.t_ns[-1]) / 1e9)
    for i in player.frames:
        msg = player.message(i, int(rec.t_ns[i]))
        for e in player.gesture_events(msg):
            out.events.append((e.stamp_ns / 1e9, "kinect", e))
    if rec.name.startswith("P1_1_1"):
        out.labels = lift_labels(rec)
        out.label_source = "MSRC-12 G1: lifts with stretched arms, from the joints"
        # The events' stamps are the file's, from its first frame: the labels' times.
        out.score = score_events([e for _t, _s, e in out.events], out.labels)
    return out


def _mcap(path: Path, settings: GestureSettings, up: tuple[float, float, float]) -> FileGestures:
    codec = Codec()
    out = FileGestures(str(path))
    detectors: dict[str, SkeletonGestures] = {}
    first: int | None = None
    last = 0
    for m in RecordingReader(path).messages():
        spec = stream_of(m.key)
        if spec is None or spec.msg_type is not Skeletons:
            continue
        try:
            msg = codec.decode(m.data, Skeletons, m.encoding)
        except ValueError:
            continue  # counted by `hricell info`; not a frame
        stream = m.key.split("/", 2)[2]
        first = msg.stamp_ns if first is None else first
        last = max(last, msg.stamp_ns)
        out.frames += 1
        det = detectors.setdefault(stream, SkeletonGestures(settings, np.asarray(up)))
        for e in det.step(msg):
            out.events.append(((e.stamp_ns - first) / 1e9, stream, e))
    out.duration_s = 0.0 if first is None else (last - first) / 1e9
    return out


def find_gestures(
    path: Path,
    settings: GestureSettings | None = None,
    up: tuple[float, float, float] = (0.0, 0.0, 1.0),
) -> FileGestures:
    """The gestures in ``path``: an ``.mcap`` recording (each ``Skeletons`` stream on
    its own, ``up`` the frame's up: +z in ``base``) or a Kinect text file (+y up).

    Raises:
        bus.errors.HricellError: The file cannot be read (which file, why).
    """
    s = settings or GestureSettings()
    return _mcap(path, s, up) if path.suffix == ".mcap" else _kinect(path, s)
