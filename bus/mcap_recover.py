"""Recovering a damaged MCAP recording: every message that can be read, into a new file.

A recording can be cut short (the recorder killed, the disk full) or corrupted (bytes
flipped on a failing disk). The data section is walked record by record by hand, so
the damage is found at a byte offset: a chunk whose CRC or compression fails is
skipped and the walk goes on at the next record (its length field framed it); a
record cut short ends the walk; a record that makes no sense (a flipped length or
opcode) is stepped over by searching for the next chunk whose CRC checks. The
summary section is ignored except for schema and channel definitions lost with a
damaged chunk. Only messages from chunks whose CRC checks are written: nothing is
invented. The output is a new, fully indexed MCAP.
"""

from __future__ import annotations

import io
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer

from bus.errors import RecordingError

__all__ = ["Damage", "RecoveryReport", "chunk_records", "recover"]

MAGIC = b"\x89MCAP0\r\n"
_HEADER = struct.Struct("<BQ")  # opcode, content length
#: Bytes of a footer record with its trailing magic: opcode, length, three fields, magic.
_FOOTER_SIZE = 9 + 20 + len(MAGIC)


@dataclass(frozen=True)
class Damage:
    """One damaged place.

    Attributes:
        offset: Byte offset of the record where the damage was found.
        problem: What is wrong there.
        skipped_to: Where reading went on (``None``: it could not).
    """

    offset: int
    problem: str
    skipped_to: int | None = None

    def __str__(self) -> str:
        tail = "nothing after it could be read" if self.skipped_to is None else (
            f"reading went on at byte {self.skipped_to}"
        )  # fmt: skip
        return f"byte {self.offset}: {self.problem}; {tail}"


@dataclass
class RecoveryReport:
    """What :func:`recover` read and wrote.

    Attributes:
        source: The damaged file.
        out: The recovered file.
        size: The damaged file's size in bytes.
        per_channel: Messages recovered per topic.
        damage: Each damaged place, in file order (empty for an intact file).
        chunks_read: Chunks whose messages were recovered.
        chunks_lost: Chunks that could not be read (their messages are lost).
        summary_intact: The file ends in a readable footer and summary.
        orphans: Messages of a channel whose definition was lost with its chunk.
    """

    source: str
    out: str
    size: int
    per_channel: dict[str, int] = field(default_factory=dict)
    damage: list[Damage] = field(default_factory=list)
    chunks_read: int = 0
    chunks_lost: int = 0
    summary_intact: bool = False
    orphans: int = 0

    @property
    def messages(self) -> int:
        """Messages recovered."""
        return sum(self.per_channel.values())

    def lines(self) -> list[str]:
        """The report as printed by ``hricell record --recover``."""
        out = [
            f"{self.source}: {self.size} bytes, "
            + ("no damage found" if not self.damage else f"{len(self.damage)} damaged place(s)")
        ]
        out += [f"  damaged at {d}" for d in self.damage]
        line = (
            f"  recovered {self.messages} messages from {self.chunks_read} chunks into "
            f"{self.out}; {self.chunks_lost} chunk(s) lost"
        )
        if self.orphans:
            line += f", {self.orphans} messages of channels defined only in lost chunks"
        if not self.summary_intact:
            line += "; the summary section was missing or damaged"
        out.append(line)
        out += [f"  {topic:<50} {n:>8}" for topic, n in sorted(self.per_channel.items())]
        return out


def _records(content: bytes) -> Iterator[tuple[int, bytes]]:
    """``(opcode, content)`` of the records packed in ``content`` (a chunk's)."""
    i = 0
    while i + _HEADER.size <= len(content):
        op, n = _HEADER.unpack_from(content, i)
        i += _HEADER.size
        yield op, content[i : i + n]
        i += n


def _parse(op: int, body: bytes) -> McapRecord | None:
    s = ReadDataStream(io.BytesIO(body))
    rec: McapRecord | None = None
    if op == Opcode.SCHEMA:
        rec = Schema.read(s)
    elif op == Opcode.CHANNEL:
        rec = Channel.read(s)
    elif op == Opcode.MESSAGE:
        rec = Message.read(s, len(body))
    elif op == Opcode.METADATA:
        rec = Metadata.read(s)
    elif op == Opcode.CHUNK:
        rec = Chunk.read(s)
    elif op == Opcode.FOOTER:
        rec = Footer.read(s)
    return rec


def chunk_records(body: bytes) -> list[McapRecord]:
    """The records of a chunk record's content; raises if its CRC or compression fails."""
    chunk = _parse(Opcode.CHUNK, body)
    assert isinstance(chunk, Chunk)
    if chunk.uncompressed_crc == 0:
        raise McapError("chunk has no CRC: its content cannot be trusted")
    return breakup_chunk(chunk, validate_crc=True)


def _summary_definitions(data: bytes) -> tuple[dict[int, Schema], dict[int, Channel]] | None:
    """Schemas and channels of the summary section, if the footer and summary read."""
    if len(data) < _FOOTER_SIZE + len(MAGIC) or not data.endswith(MAGIC):
        return None
    at = len(data) - _FOOTER_SIZE
    try:
        op, n = _HEADER.unpack_from(data, at)
        footer = _parse(op, data[at + _HEADER.size : at + _HEADER.size + n])
        if not isinstance(footer, Footer) or not 0 < footer.summary_start < at:
            return None
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for op, body in _records(data[footer.summary_start : at]):
            rec = _parse(op, body) if op in (Opcode.SCHEMA, Opcode.CHANNEL) else None
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
        return schemas, channels
    except (McapError, struct.error, ValueError, UnicodeDecodeError, EOFError):
        return None


def _resync(data: bytes, start: int) -> int | None:
    """The offset of the next chunk record at or after ``start`` whose CRC checks."""
    i = data.find(bytes([Opcode.CHUNK]), start)
    while i != -1 and i + _HEADER.size <= len(data):
        _, n = _HEADER.unpack_from(data, i)
        end = i + _HEADER.size + n
        if end <= len(data):
            try:
                chunk_records(data[i + _HEADER.size : end])
                return i
            except Exception:  # not a chunk after all: look further
                pass
        i = data.find(bytes([Opcode.CHUNK]), i + 1)
    return None


class _Copier:
    """Writes the records read into the new file, renumbering schemas and channels."""

    def __init__(
        self,
        out: Path,
        report: RecoveryReport,
        fallback: tuple[dict[int, Schema], dict[int, Channel]] | None,
    ) -> None:
        self._f = open(out, "wb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._f, compression=CompressionType.ZSTD)
        self._w.start(profile="hricell", library="hricell recover")
        self._report = report
        self._schemas: dict[int, Schema] = dict(fallback[0]) if fallback else {}
        self._channels: dict[int, Channel] = dict(fallback[1]) if fallback else {}
        self._schema_ids: dict[int, int] = {}
        self._channel_ids: dict[int, int] = {}

    def take(self, rec: McapRecord) -> None:
        if isinstance(rec, Schema):
            self._schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            self._channels[rec.id] = rec
        elif isinstance(rec, Metadata):
            self._w.add_metadata(rec.name, dict(rec.metadata))
        elif isinstance(rec, Message):
            cid = self._channel(rec.channel_id)
            if cid is None:
                self._report.orphans += 1
                return
            self._w.add_message(
                channel_id=cid,
                log_time=rec.log_time,
                publish_time=rec.publish_time,
                data=bytes(rec.data),
                sequence=rec.sequence,
            )
            topic = self._channels[rec.channel_id].topic
            self._report.per_channel[topic] = self._report.per_channel.get(topic, 0) + 1

    def _channel(self, old: int) -> int | None:
        cid = self._channel_ids.get(old)
        if cid is not None:
            return cid
        ch = self._channels.get(old)
        if ch is None:
            return None
        sid = 0
        if ch.schema_id:
            sid_new = self._schema_ids.get(ch.schema_id)
            if sid_new is None:
                s = self._schemas.get(ch.schema_id)
                if s is None:
                    return None
                sid_new = self._schema_ids[ch.schema_id] = self._w.register_schema(
                    name=s.name, encoding=s.encoding, data=s.data
                )
            sid = sid_new
        cid = self._channel_ids[old] = self._w.register_channel(
            topic=ch.topic,
            message_encoding=ch.message_encoding,
            schema_id=sid,
            metadata=dict(ch.metadata),
        )
        return cid

    def close(self) -> None:
        self._w.finish()
        self._f.close()


def recover(source: str | Path, out: str | Path) -> RecoveryReport:
    """Copy every readable message of ``source`` into the new MCAP file ``out``.

    Raises:
        RecordingError: ``source`` is missing or not MCAP, or ``out`` exists or is
            ``source``.
    """
    src, dst = Path(source), Path(out)
    if not src.is_file():
        raise RecordingError(str(src), "no such file")
    if dst.exists():
        raise RecordingError(str(dst), "exists; recovery never overwrites a file")
    data = src.read_bytes()
    if not data.startswith(MAGIC):
        raise RecordingError(str(src), "not an MCAP file (bad magic bytes)")
    report = RecoveryReport(source=str(src), out=str(dst), size=len(data))
    fallback = _summary_definitions(data)
    copier = _Copier(dst, report, fallback)
    try:
        _walk(data, copier, report)
    finally:
        copier.close()
    report.summary_intact = fallback is not None
    return report


def _walk(data: bytes, copier: _Copier, report: RecoveryReport) -> None:
    at = len(MAGIC)
    while True:
        if at + _HEADER.size > len(data):
            what = "inside a record header" if at < len(data) else "without a data end record"
            report.damage.append(Damage(at, f"file ends {what} (cut short)"))
            return
        op, n = _HEADER.unpack_from(data, at)
        end = at + _HEADER.size + n
        if op == Opcode.DATA_END:
            return  # the summary follows: its indexes are rebuilt, not copied
        problem = ""
        if op == 0 or op > max(Opcode):
            problem = f"opcode {op:#04x} is no MCAP record (corrupt)"
        elif end > len(data):
            problem = f"{Opcode(op).name.lower()} record of {n} bytes runs past the end (cut short)"
        if problem:
            report.chunks_lost += op == Opcode.CHUNK
            nxt = _resync(data, at + 1)
            report.damage.append(Damage(at, problem, nxt))
            if nxt is None:
                return
            at = nxt
            continue
        body = data[at + _HEADER.size : end]
        try:
            if op == Opcode.CHUNK:
                records = chunk_records(body)
                report.chunks_read += 1
            else:
                rec = _parse(op, body)
                records = [rec] if rec is not None else []
        except Exception as exc:  # CRC, compression, a record that does not parse
            if op == Opcode.CHUNK:
                report.chunks_lost += 1
            report.damage.append(
                Damage(at, f"{Opcode(op).name.lower()} record unreadable: {exc}", end)
            )
            at = end
            continue
        for rec in records:
            copier.take(rec)
        at = end
