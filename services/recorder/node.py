"""Recorder node: every sample on the recorded keys into the MCAP file."""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING

from bus import BaseBus, RawSample, cell_prefix
from bus.mcap_writer import ChannelLimitError, McapRecorder, describe_metadata
from services.recorder.core import RecorderSettings, free_path
from services.runtime.node import Node, Outputs, ServiceContext

if TYPE_CHECKING:
    from scene import SceneSamples

__all__ = ["RecorderNode"]


class RecorderNode(Node):
    """Subscribes raw to the configured keys and writes them as they arrive."""

    tick_period_s = 0.1

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        settings: RecorderSettings = ctx.settings
        # The recorder must not lose data to a shallow inbox.
        ctx = dataclasses.replace(ctx, queue_depth=settings.queue_depth)
        super().__init__(ctx, bus)
        self.settings = settings
        self.keys = settings.keys or (f"{cell_prefix(ctx.cell_id)}/**",)
        self.out_path = free_path(ctx.resolve(settings.out), settings.overwrite)
        self.recorder = McapRecorder(
            self.out_path,
            flush_period_s=settings.flush_period_s,
            compression=settings.compression,
            metadata=describe_metadata(
                {
                    "cell": ctx.cell_id,
                    "keys": list(self.keys),
                    "recorder": ctx.instance,
                    "host": ctx.host,
                    "start_ns": time.time_ns(),
                }
            ),
        )
        self.scene = self._scene(settings)
        self.log.info("recording", extra={"out": str(self.out_path), "keys": list(self.keys)})

    def _scene(self, settings: RecorderSettings) -> SceneSamples | None:
        """The scene maker, if the settings ask for the scene (its libraries are
        imported only then)."""
        if settings.scene is None:
            return None
        from scene import scene_schemas

        for name, data in scene_schemas().items():
            self.recorder.add_protobuf_schema(name, data)
        return settings.scene.samples(self.ctx.resolve)

    def raw_inputs(self) -> tuple[str, ...]:
        return self.keys

    def on_raw(self, sample: RawSample) -> Outputs:
        try:
            self.recorder.write(sample)
            if self.scene is not None:
                for s in self.scene.after(sample):
                    self.recorder.write(s)
        except ChannelLimitError as exc:
            self.bus.rejects.reject(sample.key, exc.problem)
        self.recorder.maybe_flush(time.time_ns())
        return ()

    def counts(self) -> dict[str, int]:
        if self.scene is None:
            return {}
        return {
            **{f"{k.replace('/', '_')}_written": v for k, v in self.scene.added.items()},
            "scene_undecodable": self.scene.undecodable,
        }

    def on_tick(self, now_ns: int) -> Outputs:
        self.recorder.maybe_flush(now_ns)
        return ()

    def close(self) -> None:
        self.recorder.close()
        self.log.info(
            "recording closed",
            extra={"out": str(self.out_path), "messages": self.recorder.messages_written},
        )
