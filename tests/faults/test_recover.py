"""Damaged recordings: cut mid-chunk, bytes flipped in a chunk or in a chunk's length,
cut in the summary, a killed recorder. ``hricell info`` reports the damage and
``hricell record --recover`` writes a valid indexed MCAP of every message that could
be read: all of those before the damage (and of intact chunks after a flipped one),
nothing invented."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from mcap.reader import make_reader

from bus import RawSample, RecordingError
from bus.codec import Codec, encoding_for
from bus.mcap_reader import RecordingReader
from bus.mcap_recover import recover
from bus.mcap_writer import McapRecorder
from bus.messages import Heartbeat, JointState, SpeedOverride

from ..conftest import REPO_ROOT

CODEC = Codec()
CHUNKS, PER_CHUNK = 6, 30
Msg = tuple[str, int, bytes]  # topic, log time, payload


@dataclass(frozen=True)
class Recording:
    path: Path
    messages: list[Msg]
    chunks: list[tuple[int, int, list[Msg]]]  # start offset, length, its messages
    data_end: int  # offset of the data end record (the summary follows)


def _samples(i: int) -> list[RawSample]:
    t = 1_700_000_000_000_000_000 + i * 1_000_000
    js = JointState(stamp_ns=t, names=("j1", "j2"), position_rad=(0.01 * i, -0.02 * i))
    ov = SpeedOverride(stamp_ns=t, scale=0.5, stop=False, seq=i)
    hb = Heartbeat(
        stamp_ns=t, service="s", kind="k", host="h", pid=1, seq=i, uptime_s=0.1, period_s=0.5
    )
    return [
        RawSample(f"hricell/c/{stream}", CODEC.encode(m), encoding_for(type(m)), t + k)
        for k, (stream, m) in enumerate(
            (("robot/joint_state", js), ("safety/speed_override", ov), ("health/s", hb))
        )
        if k == 0 or i % (k + 1) == 0
    ]


def _record(path: Path, compression: str = "zstd", close: bool = True) -> Recording:
    """A recording by the recorder's writer, flushed into CHUNKS chunks."""
    rec = McapRecorder(path, flush_period_s=1.0, compression=compression, metadata={"a": "b"})
    rec.maybe_flush(0)
    written: list[Msg] = []
    for c in range(CHUNKS):
        for j in range(PER_CHUNK):
            for s in _samples(c * PER_CHUNK + j):
                rec.write(s)
                written.append((s.key, s.received_ns, s.payload))
        assert rec.maybe_flush(int((c + 1) * 1e9))
    if not close:
        data = path.read_bytes()  # what a killed recorder leaves: no summary
        rec.close()
        path.write_bytes(data)
        return Recording(path, written, [], len(data))
    rec.close()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    idx = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(idx) == CHUNKS
    chunks = [
        (
            c.chunk_start_offset,
            c.chunk_length,
            [m for m in written if c.message_start_time <= m[1] <= c.message_end_time],
        )
        for c in idx
    ]
    assert sum(len(c[2]) for c in chunks) == len(written)
    data = path.read_bytes()
    data_end = data.rindex(b"\x0f" + (4).to_bytes(8, "little"))  # opcode, 4-byte CRC
    return Recording(path, written, chunks, data_end)


def _read_with_mcap(path: Path) -> list[Msg]:
    """The messages as the standard mcap reader reads them through the index."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes, "no index in the recovered file"
        return [(ch.topic, m.log_time, bytes(m.data)) for _, ch, m in reader.iter_messages()]


def _damaged(tmp: Path, rec: Recording, data: bytes) -> Path:
    bad = tmp / "damaged.mcap"
    bad.write_bytes(data)
    return bad


def _expect(rec: Recording, chunks: list[int]) -> list[Msg]:
    return [m for i in chunks for m in rec.chunks[i][2]]


def _flip(data: bytes, at: int) -> bytes:
    return data[:at] + bytes([data[at] ^ 0xFF]) + data[at + 1 :]


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_bytes_flipped_in_a_chunk_lose_that_chunk_only(tmp_path: Path, compression: str) -> None:
    rec = _record(tmp_path / "rec.mcap", compression)
    start, length, _ = rec.chunks[2]
    data = rec.path.read_bytes()
    bad = _damaged(tmp_path, rec, _flip(_flip(data, start + length - 40), start + length - 7))
    # Readers (`hricell info`, safety-check, diagnose) read past the damaged chunk and
    # name it: every message of the other chunks, in log-time order.
    reader = RecordingReader(bad)
    read = [(m.key, m.log_time_ns, m.data) for m in reader.messages()]
    assert read == sorted(_expect(rec, [0, 1, 3, 4, 5]), key=lambda m: m[1])
    assert reader.damage is not None and f"chunk at byte {start} unreadable" in reader.damage
    assert "s into the recording are lost, the rest was read" in reader.damage
    report = recover(bad, tmp_path / "out.mcap")
    assert _read_with_mcap(tmp_path / "out.mcap") == _expect(rec, [0, 1, 3, 4, 5])
    assert [d.offset for d in report.damage] == [start]
    assert report.chunks_lost == 1 and report.chunks_read == CHUNKS - 1
    assert report.summary_intact


def test_cut_mid_chunk_keeps_every_chunk_before_it(tmp_path: Path) -> None:
    rec = _record(tmp_path / "rec.mcap")
    start, length, _ = rec.chunks[3]
    bad = _damaged(tmp_path, rec, rec.path.read_bytes()[: start + length // 2])
    report = recover(bad, tmp_path / "out.mcap")
    got = _read_with_mcap(tmp_path / "out.mcap")
    assert got == _expect(rec, [0, 1, 2])
    assert [d.offset for d in report.damage] == [start]
    assert "cut short" in report.damage[0].problem and report.damage[0].skipped_to is None
    assert not report.summary_intact
    # Per channel, as printed.
    topics = {t for t, _, _ in got}
    assert report.per_channel == {t: sum(1 for m in got if m[0] == t) for t in topics}


def test_a_flipped_chunk_length_is_stepped_over_to_the_next_good_chunk(tmp_path: Path) -> None:
    rec = _record(tmp_path / "rec.mcap")
    start, _, _ = rec.chunks[3]
    bad = _damaged(tmp_path, rec, _flip(rec.path.read_bytes(), start + 6))  # length's high byte
    report = recover(bad, tmp_path / "out.mcap")
    assert _read_with_mcap(tmp_path / "out.mcap") == _expect(rec, [0, 1, 2, 4, 5])
    assert report.damage[0].offset == start
    assert report.damage[0].skipped_to == rec.chunks[4][0]


def test_cut_in_the_summary_recovers_everything(tmp_path: Path) -> None:
    rec = _record(tmp_path / "rec.mcap")
    data = rec.path.read_bytes()
    bad = _damaged(tmp_path, rec, data[: rec.data_end + (len(data) - rec.data_end) // 2])
    report = recover(bad, tmp_path / "out.mcap")
    assert _read_with_mcap(tmp_path / "out.mcap") == rec.messages
    assert report.damage == [] and not report.summary_intact
    assert RecordingReader(tmp_path / "out.mcap").summarize().metadata == {"hricell": {"a": "b"}}


def test_a_killed_recorder_loses_nothing_it_flushed(tmp_path: Path) -> None:
    rec = _record(tmp_path / "rec.mcap", close=False)
    report = recover(rec.path, tmp_path / "out.mcap")
    assert _read_with_mcap(tmp_path / "out.mcap") == rec.messages
    assert len(report.damage) == 1 and "without a data end record" in report.damage[0].problem


def test_an_intact_file_is_copied_whole(tmp_path: Path) -> None:
    rec = _record(tmp_path / "rec.mcap")
    report = recover(rec.path, tmp_path / "out.mcap")
    assert report.damage == [] and report.summary_intact
    assert _read_with_mcap(tmp_path / "out.mcap") == rec.messages


def test_recovery_refuses_to_overwrite_and_non_mcap(tmp_path: Path) -> None:
    rec = _record(tmp_path / "rec.mcap")
    with pytest.raises(RecordingError, match="never overwrites"):
        recover(rec.path, rec.path)
    (tmp_path / "x.mcap").write_bytes(b"not mcap at all")
    with pytest.raises(RecordingError, match="bad magic"):
        recover(tmp_path / "x.mcap", tmp_path / "y.mcap")


def test_hricell_record_recover_reports_the_damage(tmp_path: Path) -> None:
    rec = _record(tmp_path / "rec.mcap")
    start, length, _ = rec.chunks[4]
    bad = _damaged(tmp_path, rec, rec.path.read_bytes()[: start + length - 3])
    info = subprocess.run(
        [sys.executable, "-m", "tools.cli", "info", str(bad)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert info.returncode == 1 and "DAMAGED" in info.stdout
    out = tmp_path / "out.mcap"
    run = subprocess.run(
        [sys.executable, "-m", "tools.cli", "record", "--recover", str(bad), "--out", str(out)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert run.returncode == 1, run.stderr
    assert f"damaged at byte {start}" in run.stdout
    expected = _expect(rec, [0, 1, 2, 3])
    assert f"recovered {len(expected)} messages from 4 chunks" in run.stdout
    assert "hricell/c/robot/joint_state" in run.stdout
    assert _read_with_mcap(out) == expected
    assert RecordingReader(out).summarize().indexed
    again = subprocess.run(
        [sys.executable, "-m", "tools.cli", "record", "--recover", str(bad), "--out", str(out)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert again.returncode == 2 and "never overwrites" in again.stderr


def test_hricell_info_counts_every_message_past_a_flipped_chunk(tmp_path: Path) -> None:
    """Issue 26, row 10: `info` (and safety-check, diagnose, through the same reader)
    stopped at a flipped chunk and hid every message after it."""
    rec = _record(tmp_path / "rec.mcap")
    start, length, _ = rec.chunks[2]
    bad = _damaged(tmp_path, rec, _flip(rec.path.read_bytes(), start + length - 40))
    info = subprocess.run(
        [sys.executable, "-m", "tools.cli", "info", str(bad)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert info.returncode == 1 and "DAMAGED" in info.stdout, info.stdout
    assert f"chunk at byte {start} unreadable" in info.stdout
    kept = _expect(rec, [0, 1, 3, 4, 5])
    for topic in sorted({m[0] for m in kept}):
        n = sum(m[0] == topic for m in kept)
        assert any(topic in line and str(n) in line.split() for line in info.stdout.splitlines()), (
            topic, n, info.stdout,
        )  # fmt: skip
