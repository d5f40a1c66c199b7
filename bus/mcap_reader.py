"""Reading hricell (and compatible) MCAP recordings, including damaged ones.

A complete file is read through its index in log-time order. A file without a
summary (a killed recorder) or with damage (cut mid-chunk, flipped bytes) is
read linearly; everything before the damage is returned and the damage is
described in :attr:`RecordingReader.damage`.
"""

from __future__ import annotations

import io
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import zenoh
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from bus.codec import JSON_ENCODING, PROTOBUF_ENCODING
from bus.errors import RecordingError

__all__ = ["RecordedMessage", "RecordingReader", "RecordingSummary"]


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
                for meta in reader.iter_metadata():
                    self.metadata[meta.name] = dict(meta.metadata)
                f.seek(0, io.SEEK_SET)
                count = 0
                try:
                    for schema, channel, msg in reader.iter_messages(log_time_order=True):
                        if self._wanted(channel.topic, cache):
                            count += 1
                            yield RecordedMessage(
                                key=channel.topic,
                                schema=schema.name if schema else "",
                                encoding=self._encoding(channel, schema),
                                log_time_ns=msg.log_time,
                                data=bytes(msg.data),
                            )
                    return
                except Exception as exc:  # damage inside an indexed file
                    self.damage = (
                        f"damaged chunk after {count} messages: {type(exc).__name__}: {exc}"
                    )
                    return
            self.indexed = False
            f.seek(0, io.SEEK_SET)
            yield from self._linear(f, cache)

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
