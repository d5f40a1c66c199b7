"""A recording's streams as arrays, for the MCAP mode of ``hricell diagnose``.

Reads any MCAP file that follows docs/recording-format.md: the cell from the keys
(``hricell/<cell>/<stream>``), joint states (``robot/joint_state``, and the
simulator's ``sim/truth/joint_state``), marker points (``sim/truth/markers``), the
tracked tool (``tracking/arm``), skeletons (``human/skeletons``,
``sim/truth/skeletons``), the robot's status, the commands and speed overrides
that drove it, and each camera's depth frames with their ``camera_info``. Time is
each message's ``stamp_ns`` (the sensor's clock); commands and overrides are
placed at the recorder's receive time (``log_time``), when the robot got them.

Depth images are large, so at most ``max_frames`` per camera are kept, evenly
spread over the recording (every frame is counted; only the kept ones are
decoded). A message that does not decode is counted and reported as
``file:key:#n: what is wrong`` and nothing else is lost.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.codec import Codec
from bus.errors import RecordingError
from bus.mcap_reader import RecordingReader
from bus.messages import (
    ArmEstimate,
    CameraInfo,
    DriverCommand,
    JointState,
    RawImage,
    RobotStatus,
    Skeletons,
    SpeedOverride,
    TruthPoints,
)
from sensors.camera_frames import depth_m
from sensors.pinhole import Intrinsics

__all__ = [
    "DepthFrames",
    "PointSeries",
    "RecordedStreams",
    "Series",
    "read_recording",
]

Array = NDArray[np.float64]


@dataclass
class Series:
    """Samples of named channels: ``values`` is ``len(t_ns) x len(names)``."""

    t_ns: NDArray[np.int64]
    names: list[str]
    values: Array
    #: Joint torques (``effort_nm``) at the same samples, N m; None where the stream
    #: carries none.
    effort_nm: Array | None = None

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass
class PointSeries:
    """Named 3D points over time: ``points`` is ``len(t_ns) x len(names) x 3`` (NaN
    where a point is missing in a sample)."""

    t_ns: NDArray[np.int64]
    names: list[str]
    points: Array


@dataclass
class DepthFrames:
    """The kept depth frames of one camera.

    Attributes:
        camera: Camera name.
        stamps_ns: Stamp of each kept frame.
        images_m: Depth in metres (0 = no data), one (H, W) array per kept frame.
        intrinsics: From the first ``camera_info`` (None if the recording has none).
        total: Depth frames in the recording (kept or not).
    """

    camera: str
    stamps_ns: list[int] = field(default_factory=list)
    images_m: list[Array] = field(default_factory=list)
    intrinsics: Intrinsics | None = None
    total: int = 0


@dataclass
class RecordedStreams:
    """Everything the diagnosis uses from one recording (``frame_stamps_ns``: every
    camera frame's stamp, from its ``camera_info``, kept or not)."""

    path: str
    cell: str
    joints: Series | None = None
    truth_joints: Series | None = None
    markers: PointSeries | None = None
    tool: Series | None = None
    skeletons: PointSeries | None = None
    truth_skeletons: PointSeries | None = None
    status: list[tuple[int, RobotStatus]] = field(default_factory=list)
    commands: list[tuple[int, DriverCommand]] = field(default_factory=list)
    overrides: dict[str, list[tuple[int, SpeedOverride]]] = field(default_factory=dict)
    depth: dict[str, DepthFrames] = field(default_factory=dict)
    frame_stamps_ns: dict[str, list[int]] = field(default_factory=dict)
    bad_messages: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def span_ns(self) -> tuple[int, int]:
        """First and last stamp of the joint states (or of any stream)."""
        for s in (self.joints, self.truth_joints, self.tool):
            if s is not None and len(s):
                return int(s.t_ns[0]), int(s.t_ns[-1])
        if self.markers is not None and len(self.markers.t_ns):
            return int(self.markers.t_ns[0]), int(self.markers.t_ns[-1])
        stamps = [t for f in self.depth.values() for t in f.stamps_ns]
        if stamps:
            return min(stamps), max(stamps)
        raise RecordingError(self.path, "no joint states, markers or depth frames to diagnose")


class _Thinned:
    """Keeps every ``stride``-th item, doubling the stride when more than ``2 n``
    are kept: at most ``2 n``, evenly spread, without knowing the total."""

    def __init__(self, n: int) -> None:
        self.n, self.stride, self.count = n, 1, 0
        self.kept: list[tuple[int, tuple[bytes, str]]] = []

    def offer(self, index_key: int, data: tuple[bytes, str]) -> None:
        if self.count % self.stride == 0:
            self.kept.append((index_key, data))
            if len(self.kept) > 2 * self.n:
                self.kept = self.kept[::2]
                self.stride *= 2
        self.count += 1

    def final(self) -> list[tuple[int, tuple[bytes, str]]]:
        if len(self.kept) <= self.n:
            return self.kept
        pick = np.linspace(0, len(self.kept) - 1, self.n).round().astype(int)
        return [self.kept[i] for i in pick]


_TYPES: dict[str, type[msgspec.Struct]] = {
    "robot/joint_state": JointState,
    "sim/truth/joint_state": JointState,
    "sim/truth/markers": TruthPoints,
    "tracking/arm": ArmEstimate,
    "human/skeletons": Skeletons,
    "sim/truth/skeletons": Skeletons,
    "robot/status": RobotStatus,
    "robot/driver/command": DriverCommand,
    "safety/speed_override": SpeedOverride,
    "robot/driver/override": SpeedOverride,
}


def _cell_of(key: str) -> tuple[str, str] | None:
    parts = key.split("/", 2)
    if len(parts) < 3 or parts[0] != "hricell":
        return None
    return parts[1], parts[2]


def read_recording(path: str | Path, max_frames: int = 24) -> RecordedStreams:
    """Read ``path`` (see the module docstring).

    Raises:
        RecordingError: The file is missing, not MCAP, or holds streams of several cells.
    """
    reader = RecordingReader(path)
    decoders = {k: msgspec.json.Decoder(t) for k, t in _TYPES.items()}
    codec = Codec()
    out = RecordedStreams(str(path), "")
    raw: dict[str, list[tuple[int, object]]] = {k: [] for k in _TYPES}
    thin: dict[str, _Thinned] = {}
    infos: dict[str, CameraInfo] = {}
    seen: dict[str, int] = {}
    cells: set[str] = set()
    for m in reader.messages():
        split = _cell_of(m.key)
        if split is None:
            continue
        cell, stream = split
        cells.add(cell)
        n = seen[m.key] = seen.get(m.key, 0) + 1
        if stream.startswith("camera/") and stream.endswith("/depth"):
            cam = stream.split("/")[1]
            # Kept with their encoding: frames are protobuf, or JSON in older recordings.
            thin.setdefault(cam, _Thinned(max_frames)).offer(m.log_time_ns, (m.data, m.encoding))
            continue
        if stream.startswith("camera/") and stream.endswith("/camera_info"):
            cam = stream.split("/")[1]
            try:
                info = codec.decode(m.data, CameraInfo, m.encoding)
            except (msgspec.DecodeError, msgspec.ValidationError, ValueError) as exc:
                _bad(out, m.key, n, exc)
                continue
            infos.setdefault(cam, info)
            out.frame_stamps_ns.setdefault(cam, []).append(info.stamp_ns)
            continue
        dec = decoders.get(stream)
        if dec is None:
            continue
        try:
            raw[stream].append((m.log_time_ns, dec.decode(m.data)))
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError) as exc:
            _bad(out, m.key, n, exc)
    if reader.damage:
        out.warnings.append(f"{path}: {reader.damage}; the messages before it are used")
    if len(cells) > 1:
        raise RecordingError(str(path), f"holds several cells: {', '.join(sorted(cells))}")
    out.cell = next(iter(cells), "")
    out.joints = _joints(raw["robot/joint_state"], out, "robot/joint_state")
    out.truth_joints = _joints(raw["sim/truth/joint_state"], out, "sim/truth/joint_state")
    out.markers = _points(raw["sim/truth/markers"])
    out.tool = _tool(raw["tracking/arm"])
    out.skeletons = _skeletons(raw["human/skeletons"])
    out.truth_skeletons = _skeletons(raw["sim/truth/skeletons"])
    status: list[RobotStatus] = [m for _, m in raw["robot/status"]]  # type: ignore[misc]
    out.status = sorted(((m.stamp_ns, m) for m in status), key=lambda x: x[0])
    out.commands = [(t, m) for t, m in raw["robot/driver/command"]]  # type: ignore[misc]
    for key in ("safety/speed_override", "robot/driver/override"):
        if raw[key]:
            out.overrides[key] = [(t, m) for t, m in raw[key]]  # type: ignore[misc]
    for cam, th in thin.items():
        out.depth[cam] = _frames(cam, th, infos.get(cam), out)
    for stamps in out.frame_stamps_ns.values():
        stamps.sort()
    return out


def _bad(out: RecordedStreams, key: str, n: int, exc: Exception) -> None:
    out.bad_messages[key] = out.bad_messages.get(key, 0) + 1
    if out.bad_messages[key] <= 3:
        out.warnings.append(f"{out.path}:{key}:#{n}: {exc}; message skipped")


def _joints(items: list[tuple[int, object]], out: RecordedStreams, key: str) -> Series | None:
    msgs: list[JointState] = [m for _, m in items]  # type: ignore[misc]
    if not msgs:
        return None
    names = list(msgs[0].names)
    keep = [m for m in msgs if list(m.names) == names]
    if len(keep) < len(msgs):
        out.warnings.append(
            f"{out.path}:{key}: {len(msgs) - len(keep)} joint states name other joints "
            f"than the first ({', '.join(names)}); skipped"
        )
    keep.sort(key=lambda m: m.stamp_ns)
    t = np.array([m.stamp_ns for m in keep], dtype=np.int64)
    q = np.array([m.position_rad for m in keep], dtype=float)
    uniq = np.concatenate([[True], np.diff(t) > 0])
    with_effort = sum(len(m.effort_nm) == len(names) for m in keep)
    effort = None
    if with_effort == len(keep):
        effort = np.array([m.effort_nm for m in keep], dtype=float)[uniq]
    elif with_effort:
        out.warnings.append(
            f"{out.path}:{key}.effort_nm: {len(keep) - with_effort} of {len(keep)} joint "
            f"states carry no torque per joint; torques not diagnosed"
        )
    return Series(t[uniq], names, q[uniq], effort)


def _points(items: list[tuple[int, object]]) -> PointSeries | None:
    msgs: list[TruthPoints] = sorted((m for _, m in items), key=lambda m: m.stamp_ns)  # type: ignore[misc]
    if not msgs:
        return None
    names = sorted({n for m in msgs for n in m.names})
    pts = np.full((len(msgs), len(names), 3), np.nan)
    for i, m in enumerate(msgs):
        for n, p in zip(m.names, m.positions_m, strict=True):
            pts[i, names.index(n)] = p
    return PointSeries(np.array([m.stamp_ns for m in msgs], dtype=np.int64), names, pts)


def _tool(items: list[tuple[int, object]]) -> Series | None:
    arm: list[ArmEstimate] = [m for _, m in items]  # type: ignore[misc]
    msgs = sorted((m for m in arm if m.tool_position_m is not None), key=lambda m: m.stamp_ns)
    if not msgs:
        return None
    t = np.array([m.stamp_ns for m in msgs], dtype=np.int64)
    return Series(t, ["x_m", "y_m", "z_m"], np.array([m.tool_position_m for m in msgs]))


def _skeletons(items: list[tuple[int, object]]) -> PointSeries | None:
    msgs: list[Skeletons] = sorted((m for _, m in items), key=lambda m: m.stamp_ns)  # type: ignore[misc]
    if not msgs:
        return None
    names = sorted({f"{p.track_id}/{j.name}" for m in msgs for p in m.people for j in p.joints})
    if not names:
        return None
    index = {n: i for i, n in enumerate(names)}
    pts = np.full((len(msgs), len(names), 3), np.nan)
    for i, m in enumerate(msgs):
        for p in m.people:
            for j in p.joints:
                pts[i, index[f"{p.track_id}/{j.name}"]] = j.position_m
    return PointSeries(np.array([m.stamp_ns for m in msgs], dtype=np.int64), names, pts)


def _frames(cam: str, th: _Thinned, info: CameraInfo | None, out: RecordedStreams) -> DepthFrames:
    frames = DepthFrames(cam, total=th.count)
    codec = Codec()
    for k, (_, (data, encoding)) in enumerate(th.final()):
        try:
            msg = codec.decode(data, RawImage, encoding)
            img = depth_m(msg)
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError) as exc:
            _bad(out, f"hricell/{out.cell}/camera/{cam}/depth", k + 1, exc)
            continue
        frames.stamps_ns.append(msg.stamp_ns)
        frames.images_m.append(img)
    order = np.argsort(frames.stamps_ns, kind="stable")
    frames.stamps_ns = [frames.stamps_ns[i] for i in order]
    frames.images_m = [frames.images_m[i] for i in order]
    if info is not None:
        kk = info.K
        d = (*info.D[:5], *(0.0,) * max(0, 5 - len(info.D)))
        frames.intrinsics = Intrinsics(
            width=info.width,
            height=info.height,
            fx=kk[0],
            fy=kk[4],
            cx=kk[2],
            cy=kk[5],
            dist=(d[0], d[1], d[2], d[3], d[4]),
        )
    return frames
