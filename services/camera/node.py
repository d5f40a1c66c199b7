"""Camera node: publishes rgb, depth and camera_info from a device or a recording."""

from __future__ import annotations

import threading

import zenoh

from bus import BaseBus
from bus.mcap_reader import RecordingReader
from services.camera.core import CameraSettings, frame_messages
from services.camera.sources import CameraSource, SourceContext, source_class
from services.runtime.node import HeartbeatSource, Node, Pacer, ServiceContext

__all__ = ["CameraNode"]


class CameraNode(Node):
    """One camera on the bus (``camera/<name>/...``)."""

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        super().__init__(ctx, bus)
        self.settings: CameraSettings = ctx.settings
        self.published = 0
        s = self.settings
        self.source: CameraSource | None = None
        if s.source == "replay":
            RecordingReader(ctx.resolve(s.file))  # fail now if the file is missing
        else:  # opened now: a missing library or device fails the start, in one line
            self.source = source_class(s.source).open(
                SourceContext(
                    name=s.name,
                    file=str(ctx.resolve(s.file)) if s.file else "",
                    serial=s.serial,
                    width=s.width,
                    height=s.height,
                    fps=s.fps,
                    loop=s.loop,
                    settings=s.source_settings,
                )
            )

    def _replay(self, stop: threading.Event, heart: HeartbeatSource) -> None:
        s = self.settings
        src = s.from_camera or s.name
        path = self.ctx.resolve(s.file)
        prefix = f"/camera/{src}/"
        pattern = zenoh.KeyExpr(f"hricell/*/camera/{src}/**")
        pacer = Pacer(s.rate, idle=heart.maybe_beat)
        while not stop.is_set():
            reader = RecordingReader(path)
            first: int | None = None
            pacer.restart()
            for m in reader.messages():
                if not pattern.intersects(zenoh.KeyExpr(m.key)):
                    continue
                first = m.log_time_ns if first is None else first
                if not pacer.wait(m.log_time_ns - first, stop):
                    return
                stream = m.key.split(prefix, 1)[1]
                self.bus.publish_raw(self.bus.key(f"camera/{s.name}/{stream}"), m.data, m.encoding)
                self.published += 1
            if reader.damage:
                self.log.warning("recording damaged: %s", reader.damage)
            if not s.loop:
                return

    def run(self, stop: threading.Event) -> None:
        heart = HeartbeatSource(self.ctx, self.bus, None)
        self.bus.wait_connected(timeout_s=5.0)
        s = self.settings
        try:
            if self.source is None:
                self._replay(stop, heart)
                return
            frames = self.source.frames()
            # a file plays with its sensor timing scaled by ``rate``, from the start again
            # when a stream's stamps go back (``loop``)
            pacer = Pacer(s.rate, idle=heart.maybe_beat) if self.source.paced else None
            period = int(s.points_period_s * 1e9)
            first = 0
            points_due: int | None = None
            last: dict[bool, int] = {}
            for stamp, depth, k_depth, rgb, k_rgb in frames:
                if pacer is not None:
                    is_depth = depth is not None
                    if not last or stamp < last.get(is_depth, stamp):
                        first, last = stamp, {}
                        pacer.restart()
                    last[is_depth] = stamp
                    if not pacer.wait(stamp - first, stop):
                        break
                points = None
                # by sensor time; a stream starting again (a file's loop) starts it again
                due = points_due is None or not points_due - period <= stamp < points_due
                if depth is not None and period > 0 and due:
                    points = s.points_stride_px
                    points_due = stamp + period
                for stream, msg in frame_messages(
                    s.name, stamp, depth, k_depth, rgb, k_rgb, points_stride_px=points
                ):
                    self.bus.publish(self.bus.key(stream), msg)
                    self.published += 1
                heart.maybe_beat()
                if stop.is_set():
                    break
        finally:
            if self.source is not None:
                self.source.close()
            heart.beat("stopping", "")
