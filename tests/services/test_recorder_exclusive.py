"""Two recorders never write one file (issue 26, row 7): a file another recorder is
writing is refused without truncating it, and recorders that keep old files pick
distinct free names even when they start at once."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from bus import RawSample, RecordingError
from bus.codec import Codec, encoding_for
from bus.mcap_reader import RecordingReader
from bus.mcap_writer import McapRecorder
from bus.messages import SpeedOverride
from services.recorder.core import free_path

CODEC = Codec()


def _sample(i: int) -> RawSample:
    msg = SpeedOverride(stamp_ns=1_700_000_000_000_000_000 + i, scale=0.5, stop=False, seq=i)
    return RawSample(
        "hricell/c/safety/speed_override",
        CODEC.encode(msg),
        encoding_for(SpeedOverride),
        msg.stamp_ns,
    )


def test_a_file_being_recorded_is_refused_and_left_whole(tmp_path: Path) -> None:
    path = tmp_path / "rec.mcap"
    first = McapRecorder(path)
    for i in range(50):
        first.write(_sample(i))
    first.maybe_flush(10**19)
    size = path.stat().st_size
    with pytest.raises(RecordingError, match="another recorder is writing this file"):
        McapRecorder(path)
    assert path.stat().st_size == size  # not truncated by the refused one
    for i in range(50, 60):
        first.write(_sample(i))
    first.close()
    assert len(list(RecordingReader(path).messages())) == 60
    McapRecorder(path).close()  # free once the first is closed


def test_recorders_starting_at_once_get_distinct_files(tmp_path: Path) -> None:
    path = tmp_path / "out" / "rec.mcap"
    got: list[Path] = []
    lock = threading.Lock()
    start = threading.Barrier(8)

    def pick() -> None:
        start.wait()
        p = free_path(path, overwrite=False)
        with lock:
            got.append(p)

    threads = [threading.Thread(target=pick) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(got)) == 8 and all(p.exists() for p in got)
    assert path in got and path.with_name("rec.7.mcap") in got
    (tmp_path / "a_file").write_text("")
    with pytest.raises(RecordingError, match="cannot create"):
        free_path(tmp_path / "a_file" / "rec.mcap", overwrite=False)
