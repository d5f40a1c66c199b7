"""Skeleton player node: publishes the recording on ``human/skeletons`` in real time."""

from __future__ import annotations

import threading
import time

from bus import BaseBus
from sensors.kinect_recordings import load_skeleton_recording
from services.runtime.node import HeartbeatSource, Node, Pacer, ServiceContext
from services.skeleton_player.core import SkeletonPlayerCore, SkeletonPlayerSettings

__all__ = ["SkeletonPlayerNode"]


class SkeletonPlayerNode(Node):
    """Plays a recorded person as if a skeleton tracker saw them now.

    Each frame is stamped with the wall clock at the start of playback plus its
    recorded offset (divided by ``rate``), so consumers see live sensor stamps
    with the recording's jitter.
    """

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        super().__init__(ctx, bus)
        self.settings: SkeletonPlayerSettings = ctx.settings
        self.core = SkeletonPlayerCore(
            load_skeleton_recording(ctx.resolve(self.settings.file)), self.settings
        )
        self.key = bus.key("human/skeletons")
        self.gestures_key = bus.key("human/gestures")
        self.published = self.gestures = 0

    def run(self, stop: threading.Event) -> None:
        heart = HeartbeatSource(self.ctx, self.bus, None)
        self.bus.wait_connected(timeout_s=5.0)  # so the first messages are routed
        pacer = Pacer(self.settings.rate, idle=heart.maybe_beat)
        try:
            while not stop.is_set():
                pacer.restart()
                start_ns = time.time_ns()
                for i in self.core.frames:
                    offset = self.core.offset_ns(i)
                    if not pacer.wait(offset, stop):
                        break
                    stamp_ns = start_ns + (
                        int(offset / self.settings.rate) if self.settings.rate else offset
                    )
                    msg = self.core.message(i, stamp_ns)
                    self.bus.publish(self.key, msg)
                    self.published += 1
                    for event in self.core.gesture_events(msg):
                        self.bus.publish(self.gestures_key, event)
                        self.gestures += 1
                if not self.settings.loop:
                    break
            self.log.info(
                "playback finished",
                extra={"published": self.published, "gestures": self.gestures},
            )
        finally:
            heart.beat("stopping", "")
