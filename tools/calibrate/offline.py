"""Offline: feed a procedure the messages of an MCAP recording."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import msgspec

from bus import Codec
from bus.errors import CalibrationError, RecordingError
from bus.mcap_reader import RecordingReader
from services.calibration.procedures import Procedure, Solution

__all__ = ["feed_recording", "solve_recording"]


def feed_recording(proc: Procedure, path: Path, every: int = 1) -> Counter[str]:
    """Give ``proc`` every message of its streams in ``path`` (images: every Nth per stream).

    Keys are ``hricell/<cell>/<stream>``; any cell is accepted.

    Returns:
        Messages per key in the recording (all keys, for error messages).

    Raises:
        CalibrationError: Not an MCAP file, an empty recording, a stream that does not
            decode (``file:key: problem``), or a procedure error (prefixed with the file).
    """
    try:
        reader = RecordingReader(path)
    except RecordingError as exc:
        raise CalibrationError(str(exc)) from None
    codec = Codec()
    wanted = proc.inputs()
    per_key: Counter[str] = Counter()
    images: Counter[str] = Counter()
    for m in reader.messages():
        per_key[m.key] += 1
        parts = m.key.split("/", 2)
        stream = parts[2] if len(parts) == 3 else ""
        msg_type = wanted.get(stream)
        if msg_type is None:
            continue
        if msg_type.SCHEMA == "foxglove.RawImage":
            images[stream] += 1
            if (images[stream] - 1) % max(every, 1):
                continue
        try:
            msg = codec.decode(m.data, msg_type, m.encoding)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            problem = f"not a valid {msg_type.SCHEMA}: {exc}"
            raise CalibrationError(f"{path}:{m.key}: {problem}") from None
        try:
            proc.add(stream, msg)
        except CalibrationError as exc:
            raise CalibrationError(f"{path}:{exc.problem}") from None
    if reader.damage:
        print(f"  warning: {path} is damaged ({reader.damage}); used the messages before it")
    if not per_key:
        raise CalibrationError(f"{path}: empty recording (no messages)")
    return per_key


def solve_recording(proc: Procedure, path: Path, every: int = 1) -> Solution:
    """:func:`feed_recording`, then solve; a missing stream names what the file does hold.

    Raises:
        CalibrationError: As :func:`feed_recording`, or the procedure cannot solve.
    """
    per_key = feed_recording(proc, path, every)
    missing = [s for s in proc.inputs() if not proc.messages[s] and "camera_info" not in s]
    if missing:
        cams = sorted({k.split("/")[3] for k in per_key if k.split("/")[2:3] == ["camera"]})
        raise CalibrationError(
            f"{path}: no messages on {', '.join(missing)}; "
            f"cameras in the recording: {', '.join(cams) or 'none'}"
        )
    try:
        return proc.solve()
    except CalibrationError as exc:
        raise CalibrationError(f"{path}: {exc.problem}") from None
