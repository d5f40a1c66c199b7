"""Reading hricell (and compatible) MCAP recordings, including damaged ones.

A complete file is read through its index in log-time order, chunk by chunk: a
chunk whose CRC or compression fails (bytes flipped on a failing disk) is skipped,
named with its byte offset and the time range it held in
:attr:`RecordingReader.damage`, and every other chunk is read. A file without a
summary (a killed recorder, a file cut short) is read linearly; everything before
the damage is returned (``hricell record --recover`` reads past it).
"""

from __future__ import annotations

import heapq
import io
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import zenoh
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, ChunkIndex, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.summary import Summary

from bus.codec import JSON_ENCODING, PROTOBUF_ENCODING
from bus.errors import RecordingError
from bus.mcap_recover import chunk_records

__all__ = ["RecordedMessage", "RecordingReader", "RecordingSummary"]

_RECORD_HEADER = struct.Struct("<BQ")  # opcode, content length


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    """One message of a recording.

    Attributes:
        key: The bus key (MCAP channel topic).
        schema: Schema name ("" for schemaless JSON).
        encoding: The zenoh encoding to republish it with.
        log_time_ns: When the recorder received it.
        data: The payload bytes, untouched.
    """

    key: str
    schema: str
    encoding: str
    log_time_ns: int
    data: bytes


@dataclass
class RecordingSummary:
    """What a recording holds (from :meth:`RecordingReader.summarize`)."""

    path: str
    messages: int = 0
    per_key: dict[str, int] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    indexed: bool = False
    damage: str | None = None
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        """Seconds between the first and last message (0 if fewer than two)."""
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9


class RecordingReader:
    """Reads a recording's messages, optionally only those matching key expressions.

    Args:
        path: The MCAP file.
        keys: Key expressions to keep (all if empty).

    Raises:
        RecordingError: The file does not exist or is not MCAP at all.
    """

    def __init__(self, path: str | Path, keys: Sequence[str] = ()) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise RecordingError(str(self.path), "no such file")
        with open(self.path, "rb") as f:
            magic = f.read(8)
        if magic != b"\x89MCAP0\r\n":
            raise RecordingError(str(self.path), "not an MCAP file (bad magic bytes)")
        self._filters = [zenoh.KeyExpr(k) for k in keys]
        #: Set after iterating if the file was damaged: what and where.
        self.damage: str | None = None
        #: True if the last iteration used the file's index (log-time order).
        self.indexed = False
        self.metadata: dict[str, dict[str, str]] = {}

    def _wanted(self, key: str, cache: dict[str, bool]) -> bool:
        hit = cache.get(key)
        if hit is None:
            ke = zenoh.KeyExpr(key)
            hit = cache[key] = not self._filters or any(f.intersects(ke) for f in self._filters)
        return hit

    @staticmethod
    def _encoding(channel: Channel, schema: Schema | None) -> str:
        enc = channel.metadata.get("zenoh_encoding")
        if enc:
            return enc
        mime = PROTOBUF_ENCODING if channel.message_encoding == "protobuf" else JSON_ENCODING
        return f"{mime};{schema.name}" if schema and schema.name else mime

    def messages(self) -> Iterator[RecordedMessage]:
        """Every wanted message, in log-time order if the file is indexed, else file order."""
        self.damage = None
        cache: dict[str, bool] = {}
        with open(self.path, "rb") as f:
            try:
                reader = SeekingReader(f, validate_crcs=True)
                summary = reader.get_summary()
            except (McapError, OSError, ValueError, EOFError, StopIteration):
                summary = None
            if summary is not None and summary.chunk_indexes:
                self.indexed = True
                try:
                    for meta in reader.iter_metadata():
                        self.metadata[meta.name] = dict(meta.metadata)
                except Exception as exc:  # a damaged metadata record: the messages still read
                    self.damage = f"metadata unreadable: {type(exc).__name__}: {exc}"
                yield from self._indexed(f, summary, cache)
                return
            self.indexed = False
            f.seek(0, io.SEEK_SET)
            yield from self._linear(f, cache)

    def _indexed(
        self, f: io.BufferedReader, summary: Summary, cache: dict[str, bool]
    ) -> Iterator[RecordedMessage]:
        """The messages of every readable chunk, merged in log-time order (file order
        for equal times). Chunks are taken in order of their first message; one is
        read only when nothing pending is older than its first message, so no more
        chunks are held at once than overlap in time."""
        damage = [self.damage] if self.damage else []
        chunks = sorted(
            summary.chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset)
        )
        t0 = chunks[0].message_start_time
        pending: list[tuple[int, int, RecordedMessage]] = []
        seq = 0
        i = 0
        while i < len(chunks) or pending:
            while i < len(chunks) and (
                not pending or chunks[i].message_start_time <= pending[0][0]
            ):
                index = chunks[i]
                i += 1
                try:
                    records = self._chunk(f, index)
                except Exception as exc:  # CRC, compression, framing: this chunk only
                    damage.append(
                        f"chunk at byte {index.chunk_start_offset} unreadable "
                        f"({type(exc).__name__}: {exc}): its messages logged "
                        f"{(index.message_start_time - t0) / 1e9:.3f}-"
                        f"{(index.message_end_time - t0) / 1e9:.3f} s into the recording "
                        "are lost, the rest was read"
                    )
                    continue
                for rec in records:
                    if not isinstance(rec, Message):
                        continue
                    channel = summary.channels.get(rec.channel_id)
                    if channel is None or not self._wanted(channel.topic, cache):
                        continue
                    schema = summary.schemas.get(channel.schema_id)
                    msg = RecordedMessage(
                        key=channel.topic,
                        schema=schema.name if schema else "",
                        encoding=self._encoding(channel, schema),
                        log_time_ns=rec.log_time,
                        data=bytes(rec.data),
                    )
                    heapq.heappush(pending, (rec.log_time, seq, msg))
                    seq += 1
            if pending:
                yield heapq.heappop(pending)[2]
        self.damage = "; ".join(damage) or None

    @staticmethod
    def _chunk(f: io.BufferedReader, index: ChunkIndex) -> list[McapRecord]:
        """The records of the chunk ``index`` points at; raises if it is damaged."""
        f.seek(index.chunk_start_offset)
        head = f.read(_RECORD_HEADER.size)
        if len(head) != _RECORD_HEADER.size:
            raise McapError("file ends before the chunk")
        op, n = _RECORD_HEADER.unpack(head)
        if op != Opcode.CHUNK or _RECORD_HEADER.size + n != index.chunk_length:
            raise McapError(f"no chunk record of {index.chunk_length} bytes at its offset")
        body = f.read(n)
        if len(body) != n:
            raise McapError("file ends inside the chunk")
        return chunk_records(body)

    def _linear(self, f: io.BufferedReader, cache: dict[str, bool]) -> Iterator[RecordedMessage]:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        count = 0
        records = StreamReader(f, validate_crcs=True, record_size_limit=1 << 30).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception as exc:  # truncated or corrupt: keep what came before
                self.damage = (
                    f"damaged after {count} messages near byte {f.tell()}: "
                    f"{type(exc).__name__}: {exc}"
                )
                return
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Metadata):
                self.metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    self.damage = f"message {count} names unknown channel {record.channel_id}"
                    continue
                if not self._wanted(channel.topic, cache):
                    continue
                schema = schemas.get(channel.schema_id)
                count += 1
                yield RecordedMessage(
                    key=channel.topic,
                    schema=schema.name if schema else "",
                    encoding=self._encoding(channel, schema),
                    log_time_ns=record.log_time,
                    data=bytes(record.data),
                )

    def summarize(self) -> RecordingSummary:
        """Read the whole file once and count what it holds."""
        s = RecordingSummary(path=str(self.path))
        for m in self.messages():
            s.messages += 1
            s.per_key[m.key] = s.per_key.get(m.key, 0) + 1
            s.schemas[m.key] = m.schema
            s.start_ns = m.log_time_ns if s.start_ns is None else min(s.start_ns, m.log_time_ns)
            s.end_ns = m.log_time_ns if s.end_ns is None else max(s.end_ns, m.log_time_ns)
        s.indexed = self.indexed
        s.damage = self.damage
        s.metadata = dict(self.metadata)
        return s
