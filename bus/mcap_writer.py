"""MCAP writing: raw bus samples -> an MCAP file, one channel per key.

Messages are stored as the exact bytes that crossed the bus. A JSON channel
(message encoding ``json``) carries the JSON schema generated from its message
type; a protobuf channel (raw images) carries the schema's binary
FileDescriptorSet, so Foxglove decodes both. Chunks are closed at least every
``flush_period_s`` so a killed writer loses at most that much.
"""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path
from typing import IO

from mcap.writer import CompressionType, Writer

from bus.base_bus import RawSample
from bus.codec import all_json_schemas, message_encoding_of, protobuf_schema, schema_of_encoding
from bus.errors import RecordingError

__all__ = [
    "COMPRESSIONS",
    "MAX_CHANNELS",
    "PROFILE",
    "ChannelLimitError",
    "McapRecorder",
    "describe_metadata",
]

#: MCAP profile string of hricell recordings.
PROFILE = "hricell"

#: Channels (key and encoding pairs) one recording holds. MCAP numbers channels and
#: schemas with 16 bits, and keys are the senders' to choose (a recorder of
#: ``hricell/<cell>/**`` takes every one): a sender putting on ever new keys must not
#: exhaust them. A cell has a few hundred keys.
MAX_CHANNELS = 4096

#: Chunk compressions by name.
COMPRESSIONS = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


class ChannelLimitError(RecordingError):
    """A sample that would open a channel past the recording's ``max_channels``."""


class McapRecorder:
    """Writes raw samples to an MCAP file.

    Args:
        path: Output file; its folder is created if needed.
        flush_period_s: Longest time between chunk flushes, seconds.
        metadata: Stored as the ``hricell`` metadata record.
        compression: ``zstd``, ``lz4`` or ``none``.
        max_channels: Channels (key and encoding pairs) at most; samples that would
            open another are refused (:class:`ChannelLimitError`).

    Raises:
        RecordingError: The file cannot be created.
    """

    def __init__(
        self,
        path: str | Path,
        flush_period_s: float = 0.5,
        metadata: dict[str, str] | None = None,
        compression: str = "zstd",
        max_channels: int = MAX_CHANNELS,
    ) -> None:
        if not 1 <= max_channels <= MAX_CHANNELS:
            raise ValueError(f"max_channels = {max_channels}, must be in [1, {MAX_CHANNELS}]")
        self.max_channels = max_channels
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # Not truncated before it is ours: another recorder may be writing it.
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC, 0o644)
            self._file: IO[bytes] = os.fdopen(fd, "wb")
        except OSError as exc:
            raise RecordingError(str(self.path), f"cannot create: {exc.strerror}") from None
        try:
            fcntl.flock(self._file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._file.close()
            raise RecordingError(
                str(self.path),
                "another recorder is writing this file (two recorders never write one "
                "file); give this one another `out`",
            ) from None
        self._file.truncate(0)
        self._writer = Writer(self._file, compression=COMPRESSIONS[compression])
        self._writer.start(profile=PROFILE, library="hricell")
        if metadata:
            self._writer.add_metadata("hricell", metadata)
        self._known_schemas = all_json_schemas()
        self._protobuf: dict[str, bytes] = {}  # add_protobuf_schema's
        self._schema_ids: dict[tuple[str, str], int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._sequence: dict[int, int] = {}
        self._flush_period_ns = int(flush_period_s * 1e9)
        self._last_flush_ns: int | None = None
        self.messages_written = 0
        self._closed = False

    def add_protobuf_schema(self, name: str, file_descriptor_set: bytes) -> None:
        """Record samples of the protobuf schema ``name`` as protobuf, with this binary
        FileDescriptorSet (a schema the bus's codec does not carry: Foxglove's scene
        messages, whose descriptors come from their own library)."""
        self._protobuf[name] = file_descriptor_set

    def _protobuf_schema(self, name: str) -> bytes | None:
        return self._protobuf.get(name) or protobuf_schema(name)

    def _schema_id(self, schema: str, message_encoding: str) -> int:
        if not schema:
            return 0  # schemaless JSON
        sid = self._schema_ids.get((schema, message_encoding))
        if sid is None:
            if message_encoding == "protobuf":
                # _channel_id makes a channel protobuf only when its schema has one.
                data, kind = self._protobuf_schema(schema) or b"", "protobuf"
            else:
                data, kind = self._known_schemas.get(schema, b""), "jsonschema"
            encoding = kind if data else ""
            sid = self._writer.register_schema(name=schema, encoding=encoding, data=data)
            self._schema_ids[(schema, message_encoding)] = sid
        return sid

    def _channel_id(self, key: str, encoding: str) -> int:
        cid = self._channels.get((key, encoding))
        if cid is None:
            if len(self._channels) >= self.max_channels:
                raise ChannelLimitError(
                    str(self.path),
                    f"{len(self._channels)} channels already, the most one recording "
                    f"holds: a sample on {key[:200]!r} ({encoding[:200]!r}) is not recorded",
                )
            message_encoding = message_encoding_of(encoding)
            schema = schema_of_encoding(encoding)
            if message_encoding == "protobuf" and self._protobuf_schema(schema) is None:
                message_encoding = "json"  # no schema to read it by: keep it as it was
            cid = self._writer.register_channel(
                topic=key,
                message_encoding=message_encoding,
                schema_id=self._schema_id(schema, message_encoding),
                metadata={"zenoh_encoding": encoding},
            )
            self._channels[(key, encoding)] = cid
            self._sequence[cid] = 0
        return cid

    def write(self, sample: RawSample) -> None:
        """Append one sample; ``log_time`` is its receive time.

        Raises:
            ChannelLimitError: Its key and encoding would be channel ``max_channels + 1``
                (nothing is written; the recording goes on).
        """
        cid = self._channel_id(sample.key, sample.encoding)
        seq = self._sequence[cid]
        self._sequence[cid] = seq + 1
        self._writer.add_message(
            channel_id=cid,
            log_time=sample.received_ns,
            publish_time=sample.received_ns,
            data=sample.payload,
            sequence=seq,
        )
        self.messages_written += 1

    def maybe_flush(self, now_ns: int) -> bool:
        """Close the current chunk if ``flush_period_s`` has passed; True if it flushed."""
        if self._last_flush_ns is None:
            self._last_flush_ns = now_ns
        if now_ns - self._last_flush_ns < self._flush_period_ns:
            return False
        self._writer.flush()
        self._last_flush_ns = now_ns
        return True

    def channels(self) -> dict[str, int]:
        """Channel id per recorded key."""
        return {key: cid for (key, _), cid in self._channels.items()}

    def close(self) -> None:
        """Write the summary section and close the file."""
        if self._closed:
            return
        self._closed = True
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()


def describe_metadata(values: dict[str, object]) -> dict[str, str]:
    """MCAP metadata must be strings: JSON-encode anything that is not."""
    return {k: v if isinstance(v, str) else json.dumps(v) for k, v in values.items()}
