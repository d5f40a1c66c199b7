"""The skeleton tracker ([HRI-3D] section 4's people, :mod:`perception.skeleton`) run on
recorded depth frames, outside a cell: a folder of 16-bit depth images, a recording's
``camera/<name>/depth`` stream, or a window of a running cell's, to ``human/skeletons``
and ``human/gestures`` messages (an MCAP recording, or CSV rows).

Without a robot in view and without a calibration of the camera, the frame is the
floor's (``--floor``: RANSAC plane in the frames' median, z up, origin under the
camera), and the background is the per-pixel median of all frames (someone who walks
through covers each pixel a short part of the time), as for URFD in the bench.
"""

from __future__ import annotations

import csv
import threading
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bus import BaseBus, Codec, RawSample, encoding_for
from bus.errors import HricellError, RecordingError
from bus.mcap_reader import RecordingReader
from bus.mcap_writer import McapRecorder
from bus.messages import CameraInfo, GestureEvent, RawImage, Skeletons
from perception.skeleton import SkeletonCore, TrackerSettings, gesture_message
from sensors.calibration.frames import intrinsics_of
from sensors.camera_frames import depth_m
from sensors.pinhole import Intrinsics

__all__ = [
    "DepthInput",
    "TrackStats",
    "depth_from_bus",
    "depth_from_folder",
    "depth_from_mcap",
    "median_background",
    "track",
]

Array = NDArray[np.float64]


@dataclass
class DepthInput:
    """Depth frames to track.

    Attributes:
        frames: (stamp ns, depth metres (H, W), 0 = no data), in order.
        k: The depth camera's intrinsics.
        source: What they came from (the messages' ``source``).
        left_out: Frames received and not used, by reason (a live camera's).
    """

    frames: list[tuple[int, Array]]
    k: Intrinsics
    source: str
    left_out: dict[str, int] = field(default_factory=dict)


def depth_from_folder(
    folder: Path, k: Intrinsics, mm_per_unit: float = 1.0, fps: float = 30.0
) -> DepthInput:
    """The 16-bit depth images in ``folder`` (PNG, sorted by name), each pixel
    ``mm_per_unit`` millimetres (URFD: 6000 / 65535), stamped ``1 / fps`` apart.

    Raises:
        HricellError: No such folder, no images, or one not 16-bit of ``k``'s size.
    """
    import cv2

    if not folder.is_dir():
        raise HricellError(f"{folder}: no such folder of depth images")
    paths = sorted(folder.glob("*.png"))
    if not paths:
        raise HricellError(f"{folder}: no .png depth images")
    frames = []
    for i, path in enumerate(paths):
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None or img.dtype != np.uint16 or img.ndim != 2:
            raise HricellError(f"{path}: not a 16-bit single-channel PNG")
        if img.shape != (k.height, k.width):
            raise HricellError(
                f"{path}: {img.shape[1]}x{img.shape[0]}, the intrinsics are for "
                f"{k.width}x{k.height}"
            )
        frames.append((int(i * 1e9 / fps), img.astype(float) * mm_per_unit / 1000.0))
    return DepthInput(frames, k, folder.name)


def depth_from_mcap(path: Path, camera: str) -> DepthInput:
    """``camera/<camera>/depth`` of a recording, its intrinsics from ``camera_info``.

    Raises:
        RecordingError: Not readable, or no depth frames or camera_info of ``camera``.
    """
    codec = Codec()
    frames: list[tuple[int, Array]] = []
    k: Intrinsics | None = None
    for m in RecordingReader(path).messages():
        if m.key.endswith(f"/camera/{camera}/depth"):
            msg = codec.decode(m.data, RawImage, m.encoding)
            frames.append((msg.stamp_ns, depth_m(msg)))
        elif m.key.endswith(f"/camera/{camera}/camera_info") and k is None:
            info = codec.decode(m.data, CameraInfo, m.encoding)
            k = intrinsics_of(info, f"{path}:{m.key}")
    if not frames or k is None:
        raise RecordingError(str(path), f"no camera/{camera}/depth frames with camera_info")
    return DepthInput(frames, k, camera)


def depth_from_bus(bus: BaseBus, camera: str, seconds: float) -> DepthInput:
    """``seconds`` of a running cell's ``camera/<camera>/depth`` (wall time from the
    first frame), its intrinsics from ``camera_info``; frames that do not decode, or
    not newer than the last (late, or a replayed recording starting again), are left
    out.

    Raises:
        HricellError: No depth frame with camera_info arrived in ``seconds`` plus 5 s.
    """
    frames: list[tuple[int, Array]] = []
    infos: list[CameraInfo] = []
    lock = threading.Lock()
    bad, late = [0], [0]

    def on_depth(_key: str, msg: RawImage) -> None:
        try:
            d = depth_m(msg)
        except HricellError:
            bad[0] += 1
            return
        with lock:
            if not frames or msg.stamp_ns > frames[-1][0]:
                frames.append((msg.stamp_ns, d))
            else:
                late[0] += 1

    def on_info(_key: str, msg: CameraInfo) -> None:
        with lock:
            infos[:] = [msg]

    bus.subscribe(bus.key(f"camera/{camera}/depth"), RawImage, on_depth)
    bus.subscribe(bus.key(f"camera/{camera}/camera_info"), CameraInfo, on_info)
    deadline = time.monotonic() + seconds + 5.0
    first: float | None = None
    while time.monotonic() < deadline:
        with lock:
            if first is None and frames:
                first = time.monotonic()
        if first is not None and time.monotonic() - first >= seconds:
            break
        time.sleep(0.05)
    with lock:
        got, info = list(frames), (infos[0] if infos else None)
    if not got or info is None:
        raise HricellError(
            f"camera/{camera}/depth: no frames with camera_info in {seconds + 5.0:.0f} s "
            f"({len(got)} frames, {bad[0]} undecodable); is the cell running, the camera "
            "named right?"
        )
    left_out = {name: n for name, n in (("undecodable", bad[0]), ("late", late[0])) if n}
    k = intrinsics_of(info, f"camera/{camera}/camera_info")
    return DepthInput(got, k, camera, left_out)


@dataclass
class TrackStats:
    """What a run found.

    Attributes:
        frames: Frames tracked.
        with_people: Frames with at least one person.
        tracks: Distinct track ids.
        gestures: Gesture events, in order.
        lines: The per-frame summary (one line a frame).
    """

    frames: int = 0
    with_people: int = 0
    tracks: set[int] = field(default_factory=set)
    gestures: list[GestureEvent] = field(default_factory=list)
    lines: list[str] = field(default_factory=list)


def median_background(frames: list[tuple[int, Array]]) -> Array:
    """The per-pixel median of the frames' valid depths (0 where none), metres."""
    stack = np.where(np.array([d for _, d in frames]) > 0, np.array([d for _, d in frames]), np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels: no data
        bg: Array = np.nan_to_num(np.nanmedian(stack, axis=0), nan=0.0)
    return bg


def messages(
    depth: DepthInput,
    base_T_depth: Array,
    settings: TrackerSettings | None = None,
    background_m: Array | None = None,
) -> Iterator[tuple[Skeletons, list[GestureEvent]]]:
    """Each frame's skeletons message and gesture events."""
    from services.skeleton.node import skeletons_message

    core = SkeletonCore(depth.k, base_T_depth, settings)
    if background_m is not None:
        core.background.load(background_m)
    for stamp, d in depth.frames:
        frame = core.step(stamp, d)
        yield (
            skeletons_message(frame, depth.source),
            [gesture_message(e, "base") for e in frame.events],
        )


def track(
    depth: DepthInput,
    base_T_depth: Array,
    out: Path,
    cell: str = "track",
    settings: TrackerSettings | None = None,
    background_m: Array | None = None,
) -> TrackStats:
    """Track ``depth`` and write what was found to ``out`` (``.mcap``: the cell's
    ``human/skeletons`` and ``human/gestures``; ``.csv``: one row per joint), with
    ``background_m`` as the tracker's background (:func:`median_background`; ``None``:
    the tracker learns its own).

    Raises:
        HricellError: ``out`` is neither ``.mcap`` nor ``.csv``.
    """
    if out.suffix not in (".mcap", ".csv"):
        raise HricellError(f"{out}: the output must be .mcap or .csv")
    stats = TrackStats()
    codec = Codec()
    rec = McapRecorder(out) if out.suffix == ".mcap" else None
    rows = open(out, "w", newline="") if rec is None else None  # noqa: SIM115
    writer = csv.writer(rows) if rows is not None else None
    if writer is not None:
        writer.writerow(["t_s", "track_id", "joint", "x_m", "y_m", "z_m", "confidence"])
    t0 = depth.frames[0][0]
    try:
        for sk, events in messages(depth, base_T_depth, settings, background_m):
            stats.frames += 1
            stats.with_people += bool(sk.people)
            stats.tracks |= {p.track_id for p in sk.people}
            stats.gestures += events
            t = (sk.stamp_ns - t0) / 1e9
            said = ", ".join(f"{e.gesture} {e.hand} (track {e.track_id})" for e in events)
            stats.lines.append(
                f"{stats.frames:5d} {t:7.2f} s: {len(sk.people)} people"
                + "".join(f" [{p.track_id}]" for p in sk.people)
                + (f"; {said}" if said else "")
            )
            if rec is not None:
                outs: list[tuple[str, Skeletons | GestureEvent]] = [("human/skeletons", sk)]
                outs += [("human/gestures", e) for e in events]
                for stream, msg in outs:
                    key = f"hricell/{cell}/{stream}"
                    payload = codec.encode(msg)
                    rec.write(RawSample(key, payload, encoding_for(type(msg)), msg.stamp_ns))
            elif writer is not None:
                for p in sk.people:
                    for j in p.joints:
                        writer.writerow(
                            [f"{t:.4f}", p.track_id, j.name, *(f"{v:.4f}" for v in j.position_m),
                             f"{j.confidence:.3f}"]
                        )  # fmt: skip
    finally:
        if rec is not None:
            rec.close()
        if rows is not None:
            rows.close()
    return stats
