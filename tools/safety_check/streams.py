"""Skeleton streams for the safety check: an MCAP recording of ``human/skeletons`` or a
Kinect recording (MSRC-12 / KinectReader layouts) placed in the robot base frame.

Kinect recordings are in the sensor's skeleton space. They are placed with one rigid
``base_T_kinect`` (the recorded motion is kept, walking included), built as the
skeleton player service builds it (:class:`services.skeleton_player.SkeletonPlayerCore`),
with causal joint velocities (:func:`causal_velocities`). By default the
virtual sensor looks along the robot's +x axis (rotation
:data:`sensors.kinect.CELL_T_SKELETON_SENSOR`: the recorded person, who faced the sensor, faces
the robot), placed so that the person's mean spine-base position is ``distance_m``
in front of the robot base on its x axis and the recorded feet (median over the
frames, as :class:`sim.people.PersonPlayer` puts them) are on the floor, z = 0.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.codec import Codec
from bus.errors import HricellError
from bus.mcap_reader import RecordingReader
from bus.messages import Person, Skeletons
from kinematics.transforms import apply_transform
from sensors.kinect import CELL_T_SKELETON_SENSOR
from sensors.kinect_recordings import SkeletonRecording, load_skeleton_recording
from services.skeleton_player import SkeletonPlayerCore, SkeletonPlayerSettings

__all__ = [
    "DEFAULT_DISTANCE_M",
    "KINECT_RPY_RAD",
    "Placement",
    "SkeletonStream",
    "auto_base_T_kinect",
    "causal_velocities",
    "load_skeleton_stream",
]

Array = NDArray[np.float64]

#: Default distance of the recorded person's mean spine base from the robot base, m.
DEFAULT_DISTANCE_M = 1.3
#: Orientation of the virtual Kinect in the base frame (roll, pitch, yaw): looking
#: along +x, image up = +z; equal to :data:`sensors.kinect.CELL_T_SKELETON_SENSOR`'s rotation.
KINECT_RPY_RAD = (math.pi / 2, 0.0, math.pi / 2)
#: Longest gap between two messages over which the true pose is interpolated, s.
MAX_INTERPOLATION_GAP_S = 0.2
MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class Placement:
    """Where a Kinect recording's person goes in the robot base frame.

    Attributes:
        distance_m: Mean spine-base distance in front of the robot (+x), when no
            explicit ``base_T_kinect`` is given.
        base_T_kinect: Explicit sensor pose in the base frame ``(x, y, z, roll, pitch,
            yaw)`` (m, rad), or None for the automatic placement.
        offset_m: Added to every joint position after placement (Kinect and MCAP).
    """

    distance_m: float = DEFAULT_DISTANCE_M
    base_T_kinect: tuple[float, float, float, float, float, float] | None = None
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass
class SkeletonStream:
    """A skeleton stream in the robot base frame, time from its first message.

    Attributes:
        name: Recording name (file stem).
        path: Its file.
        layout: ``mcap``, ``kinect_v1_msrc12`` or ``kinect_v2_reader``.
        messages: The messages, ``stamp_ns`` from 0 at the first one, increasing.
        skipped: Malformed rows or messages skipped (one line each).
        placement: How the person was placed (text, for the report).
        person_distance_m: Mean horizontal distance of the spine base from the robot
            base over the frames with a person (None: nobody, or no spine base).
    """

    name: str
    path: str
    layout: str
    messages: list[Skeletons]
    skipped: tuple[str, ...] = ()
    placement: str = ""
    person_distance_m: float | None = None
    stamps_ns: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.stamps_ns = [m.stamp_ns for m in self.messages]

    @property
    def duration_s(self) -> float:
        """First to last message, seconds."""
        return (self.stamps_ns[-1] - self.stamps_ns[0]) / 1e9 if self.stamps_ns else 0.0

    def latest_index(self, t_ns: int) -> int:
        """Index of the newest message stamped at or before ``t_ns`` (-1: none)."""
        return bisect.bisect_right(self.stamps_ns, t_ns) - 1

    def truth_at(self, t_ns: int) -> Skeletons | None:
        """The people at ``t_ns``: joint positions interpolated linearly between the
        messages around it (joints and tracks in both, gaps up to
        ``MAX_INTERPOLATION_GAP_S``), else held from the newest one; None before the
        first message."""
        i = self.latest_index(t_ns)
        if i < 0:
            return None
        a = self.messages[i]
        if i + 1 >= len(self.messages) or t_ns == a.stamp_ns:
            return a
        b = self.messages[i + 1]
        gap = b.stamp_ns - a.stamp_ns
        if gap > MAX_INTERPOLATION_GAP_S * 1e9 or not a.people:
            return a
        w = (t_ns - a.stamp_ns) / gap
        others = {p.track_id: {j.name: j for j in p.joints} for p in b.people}
        people = []
        for person in a.people:
            nxt = others.get(person.track_id)
            if nxt is None:
                people.append(person)
                continue
            joints = []
            for j in person.joints:
                k = nxt.get(j.name)
                if k is None:
                    joints.append(j)
                    continue
                pos = tuple(
                    pa + w * (pb - pa) for pa, pb in zip(j.position_m, k.position_m, strict=True)
                )
                joints.append(msgspec.structs.replace(j, position_m=pos))
            people.append(Person(track_id=person.track_id, joints=tuple(joints)))
        return msgspec.structs.replace(a, stamp_ns=t_ns, people=tuple(people))


def _spine_distance(messages: list[Skeletons]) -> float | None:
    d = []
    for m in messages:
        for p in m.people:
            j = p.joint("spine_base")
            if j is not None:
                d.append(math.hypot(j.position_m[0], j.position_m[1]))
    return float(np.mean(d)) if d else None


def auto_base_T_kinect(
    recording: SkeletonRecording, distance_m: float
) -> tuple[float, float, float, float, float, float]:
    """The default placement (module docstring): ``(x, y, z, roll, pitch, yaw)``.

    Raises:
        HricellError: No frame has a person with a spine base.
    """
    present = recording.person_present()
    names = recording.joint_names
    sb = names.index("spine_base")
    seen = present & (recording.confidence[:, sb] > 0)
    if not seen.any():
        raise HricellError(f"{recording.name}: no frame has a person (spine_base) to place")
    cell = apply_transform(CELL_T_SKELETON_SENSOR, recording.positions_m)
    mx, my = cell[seen, sb, :2].mean(axis=0)
    feet = [names.index(n) for n in ("foot_left", "foot_right") if n in names]
    foot_z = cell[seen][:, feet, 2][recording.confidence[seen][:, feet] > 0]
    # Without a foot, the floor is a standing adult's hip height (0.95 m) below the spine base.
    floor = float(np.median(foot_z)) if foot_z.size else float(cell[seen, sb, 2].mean()) - 0.95
    return (
        float(distance_m - mx),
        float(-my),
        float(-floor),
        *KINECT_RPY_RAD,
    )


def causal_velocities(t_ns: NDArray[np.int64], positions_m: Array, confidence: Array) -> Array:
    """Joint velocities a tracker could report at each frame's time: backward
    differences over the recorded stamps, (N, J, 3) m/s.

    The skeleton player's central differences look one frame ahead, which no live
    tracker can; a safety test must not use them. A joint absent in the frame before,
    the first frame, and a gap over ``MAX_INTERPOLATION_GAP_S`` give zero, which the
    safety core reads as "not measured" (the default human speed).
    """
    v = np.zeros_like(positions_m)
    if len(t_ns) < 2:
        return v
    dt = np.diff(t_ns).astype(np.float64) / 1e9
    v[1:] = np.diff(positions_m, axis=0) / dt[:, None, None]
    present = confidence > 0
    ok = np.zeros_like(present)
    ok[1:] = present[1:] & present[:-1] & (dt <= MAX_INTERPOLATION_GAP_S)[:, None]
    v[~ok] = 0.0
    return v


def _offset(messages: list[Skeletons], offset_m: tuple[float, float, float]) -> list[Skeletons]:
    if not any(offset_m):
        return messages
    out = []
    for m in messages:
        people = tuple(
            Person(
                track_id=p.track_id,
                joints=tuple(
                    msgspec.structs.replace(
                        j,
                        position_m=tuple(
                            x + o for x, o in zip(j.position_m, offset_m, strict=True)
                        ),
                    )
                    for j in p.joints
                ),
            )
            for p in m.people
        )
        out.append(msgspec.structs.replace(m, people=people))
    return out


def _load_kinect(path: Path, placement: Placement) -> SkeletonStream:
    rec = load_skeleton_recording(path, skip_malformed=True)
    pose = placement.base_T_kinect or auto_base_T_kinect(rec, placement.distance_m)
    xyz = tuple(float(v + o) for v, o in zip(pose[:3], placement.offset_m, strict=True))
    rpy = tuple(float(v) for v in pose[3:])
    player = SkeletonPlayerCore(
        rec,
        SkeletonPlayerSettings(
            file=str(path),
            frame_id="base",
            sensor_xyz_m=xyz,  # type: ignore[arg-type]
            sensor_rpy_rad=rpy,  # type: ignore[arg-type]
        ),
    )
    player.velocities_m_s = causal_velocities(rec.t_ns, player.positions_m, rec.confidence)
    messages = [player.message(i, stamp_ns=player.offset_ns(i)) for i in range(len(player))]
    how = "given" if placement.base_T_kinect else f"auto, {placement.distance_m:g} m"
    text = (
        f"base_T_kinect ({how}): xyz {tuple(round(v, 3) for v in xyz)} m, "
        f"rpy {tuple(round(v, 4) for v in rpy)} rad"
    )
    return SkeletonStream(
        name=rec.name,
        path=str(path),
        layout=rec.layout,
        messages=messages,
        skipped=rec.skipped,
        placement=text,
        person_distance_m=_spine_distance(messages),
    )


def _load_mcap(path: Path, placement: Placement, frame_id: str) -> SkeletonStream:
    reader = RecordingReader(path)
    codec = Codec()
    decoded: list[Skeletons] = []
    skipped: list[str] = []
    keys: set[str] = set()
    n = 0
    for m in reader.messages():
        keys.add(m.key)
        if not m.key.endswith("/human/skeletons"):
            continue
        n += 1
        try:
            msg = codec.decode(m.data, Skeletons, m.encoding)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            skipped.append(f"{path}:{m.key}[{n - 1}]: {exc}")
            continue
        if msg.frame_id != frame_id:
            raise HricellError(
                f"{path}:{m.key}.frame_id: {msg.frame_id!r}, the safety check needs "
                f"skeletons in the robot base frame {frame_id!r}"
            )
        decoded.append(msg)
    if reader.damage:
        skipped.append(f"{path}: {reader.damage}")
    if not decoded:
        what = f"{n} messages, none valid" if n else "no messages"
        found = ", ".join(sorted(keys)) or "none"
        raise HricellError(f"{path}:human/skeletons: {what} (keys in the file: {found})")
    decoded.sort(key=lambda s: s.stamp_ns)
    t0 = decoded[0].stamp_ns
    messages: list[Skeletons] = []
    for msg in decoded:
        if messages and msg.stamp_ns - t0 <= messages[-1].stamp_ns:
            skipped.append(f"{path}:human/skeletons.stamp_ns: {msg.stamp_ns} repeated")
            continue
        messages.append(msgspec.structs.replace(msg, stamp_ns=msg.stamp_ns - t0))
    messages = _offset(messages, placement.offset_m)
    return SkeletonStream(
        name=path.stem,
        path=str(path),
        layout="mcap",
        messages=messages,
        skipped=tuple(skipped),
        placement="as recorded (base frame)"
        + (f", offset {placement.offset_m} m" if any(placement.offset_m) else ""),
        person_distance_m=_spine_distance(messages),
    )


def load_skeleton_stream(
    path: str | Path, placement: Placement = Placement(), frame_id: str = "base"
) -> SkeletonStream:
    """Read a skeleton stream: MCAP (by its magic bytes) or a Kinect recording.

    Malformed rows (Kinect) and messages (MCAP) are skipped and listed in
    ``skipped``; a file that cannot be used at all raises.

    Args:
        path: The file.
        placement: Where a Kinect recording's person goes (and an offset for both).
        frame_id: The robot base frame MCAP skeletons must be in.

    Raises:
        HricellError: One line, ``file: problem`` or ``file:field: problem``.
    """
    p = Path(path)
    if not p.is_file():
        raise HricellError(f"{p}: no such file")
    with open(p, "rb") as f:
        magic = f.read(8)
    if magic == MCAP_MAGIC:
        return _load_mcap(p, placement, frame_id)
    return _load_kinect(p, placement)
