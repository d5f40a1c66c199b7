"""The Foxglove node: the cell's streams and its 3D scene to Foxglove's WebSocket server
(foxglove-sdk's), live.

Each recorded-style stream goes out on a channel named by its key, in the bytes it
crossed the bus with (JSON with its JSON schema; protobuf for what travels as
protobuf); the scene (``scene/transforms``, ``scene/entities``, ``scene/truth``) in
Foxglove's own schemas. The server, its threads and its per-client backlog are
foxglove-sdk's; this node only moves samples from the bus to its channels.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import foxglove
from bus import BaseBus, RawSample, cell_prefix
from bus.codec import all_json_schemas, message_encoding_of, protobuf_schema, schema_of_encoding
from services.foxglove.settings import FoxgloveSettings
from services.runtime.node import Node, Outputs, ServiceContext

__all__ = ["FoxgloveNode"]


class FoxgloveNode(Node):
    """Serves the cell to Foxglove clients (``ws://<bind>:<port>``)."""

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        s: FoxgloveSettings = ctx.settings
        ctx = dataclasses.replace(ctx, queue_depth=s.queue_depth)
        super().__init__(ctx, bus)
        self.settings = s
        self.context = foxglove.Context()
        self.scene = s.scene.samples(ctx.resolve) if s.scene is not None else None
        self._schemas = all_json_schemas()
        self._channels: dict[tuple[str, str], Any] = {}
        self.sent = 0
        self.server = foxglove.start_server(
            name=f"hricell {ctx.cell_id}",
            host=s.bind,
            port=s.port,
            context=self.context,
            message_backlog_size=s.backlog,
        )
        self.log.info("serving Foxglove", extra={"url": f"ws://{s.bind}:{self.server.port}"})

    def raw_inputs(self) -> tuple[str, ...]:
        prefix = cell_prefix(self.ctx.cell_id)
        return tuple(f"{prefix}/{stream}" for stream in self.settings.streams)

    def _channel(self, key: str, encoding: str) -> Any:
        ch = self._channels.get((key, encoding))
        if ch is None:
            schema_name = schema_of_encoding(encoding)
            if message_encoding_of(encoding) == "protobuf":
                data = protobuf_schema(schema_name) or b""
                if not data and self.scene is not None:
                    from scene import scene_schemas

                    data = scene_schemas().get(schema_name, b"")
                schema = foxglove.Schema(name=schema_name, encoding="protobuf", data=data)
                ch = foxglove.Channel(
                    key, schema=schema, message_encoding="protobuf", context=self.context
                )
            else:
                data = self._schemas.get(schema_name, b"")
                schema = foxglove.Schema(name=schema_name, encoding="jsonschema", data=data)
                ch = foxglove.Channel(
                    key, schema=schema, message_encoding="json", context=self.context
                )
            self._channels[(key, encoding)] = ch
        return ch

    def on_raw(self, sample: RawSample) -> Outputs:
        self._channel(sample.key, sample.encoding).log(sample.payload, log_time=sample.received_ns)
        self.sent += 1
        if self.scene is not None:
            for s in self.scene.after(sample):
                self._channel(s.key, s.encoding).log(s.payload, log_time=s.received_ns)
                self.sent += 1
        return ()

    def counts(self) -> dict[str, int]:
        out = {"port": int(self.server.port), "sent": self.sent}
        if self.scene is not None:
            out["scene_undecodable"] = self.scene.undecodable
        return out

    def close(self) -> None:
        self.server.stop()
