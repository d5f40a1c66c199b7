"""The cell's own latency from a recording: depth frame -> speed override, per camera.

A skeleton message carries its depth frame's stamp (``stamp_ns``) and names its
tracker (``source``); the tracker's camera comes from the cell config. The speed
override says which skeletons it was decided on only through ``skeletons_stamp_ns``:
the oldest of each source's newest stamp, not which source or frame. So a frame's
latency is measured as the pipeline benchmark measures it: from the frame's stamp to
the first override received (by the recorder, in its arrival order) whose
``skeletons_stamp_ns`` reaches that stamp, i.e. the first decision on this frame of
every tracker (or on newer ones, where a tracker skipped it). With one tracker, as in
the demo, that is exactly the first override decided on that frame's skeletons; with
several whose cameras are not synchronised it includes waiting for the other cameras'
next frames, which is what the cell's decision waits for too.

Two clocks start it: the frame's sensor stamp (exposure: with the simulator that
includes its modelled camera latency and any lag of its rendering), and the frame's
publication, taken as the recorder's receive time of the camera's ``camera_info`` of
the same stamp (a camera publishes it right after the depth image; the depth images
themselves are too large to record). Both end at the recorder's receive time of the
override (its MCAP ``log_time``), as every ``latency_ms`` entry of the report does.
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["FrameLatency", "summary_ms", "tracker_cameras"]


def tracker_cameras(services: Mapping[str, Any]) -> dict[str, str]:
    """Skeleton tracker instance -> its camera's name, from a cell config's parsed
    ``[services]`` table (a service's kind is its name unless it says ``kind``)."""
    out = {}
    for name, table in services.items():
        if not isinstance(table, Mapping) or table.get("kind", name) != "skeleton":
            continue
        camera = table.get("camera")
        if isinstance(camera, Mapping) and isinstance(camera.get("name"), str):
            out[name] = camera["name"]
    return out


def summary_ms(values: list[float]) -> dict[str, float | int]:
    """``p50``, ``p95``, ``p99``, ``max`` (ms, 2 decimals) and ``n`` of ``values``."""
    v = np.asarray(values, dtype=float)
    return {
        "p50": round(float(np.percentile(v, 50)), 2),
        "p95": round(float(np.percentile(v, 95)), 2),
        "p99": round(float(np.percentile(v, 99)), 2),
        "max": round(float(v.max()), 2),
        "n": len(values),
    }


@dataclass
class FrameLatency:
    """Collects, in recording order, what the depth frame -> override latency needs.

    Args:
        cameras: Tracker instance (``Skeletons.source``) -> camera name; a source not
            listed is labelled by its own name.
    """

    cameras: Mapping[str, str] = field(default_factory=dict)
    #: Per source: (stamp, recorder receive time) of each skeleton message, ns.
    frames: dict[str, list[tuple[int, int]]] = field(default_factory=dict)
    #: Per camera: stamp -> recorder receive time of its ``camera_info``, ns.
    published: dict[str, dict[int, int]] = field(default_factory=dict)
    _arrivals: list[int] = field(default_factory=list)
    _reached: list[int] = field(default_factory=list)

    def on_skeletons(self, source: str, stamp_ns: int, log_ns: int) -> None:
        """A tracker's skeleton message, received by the recorder at ``log_ns``."""
        self.frames.setdefault(source, []).append((stamp_ns, log_ns))

    def on_camera_info(self, camera: str, stamp_ns: int, log_ns: int) -> None:
        """A camera's ``camera_info`` (published with each depth frame)."""
        self.published.setdefault(camera, {})[stamp_ns] = log_ns

    def on_override(self, skeletons_stamp_ns: int | None, log_ns: int) -> None:
        """A speed override (``skeletons_stamp_ns`` None: decided on no skeletons)."""
        top = self._reached[-1] if self._reached else -1
        if skeletons_stamp_ns is not None:
            top = max(top, skeletons_stamp_ns)
        self._arrivals.append(log_ns)
        self._reached.append(top)

    def camera(self, source: str) -> str:
        """The camera of tracker ``source`` (its own name if the config has none)."""
        return self.cameras.get(source, source)

    def first_override_ns(self, stamp_ns: int) -> int | None:
        """Receive time of the first override that reached ``stamp_ns``, or None."""
        i = bisect.bisect_left(self._reached, stamp_ns)
        return self._arrivals[i] if i < len(self._arrivals) else None

    def per_camera_ms(
        self, since_ns: int | None = None, until_ns: int | None = None
    ) -> dict[str, dict[str, Any]]:
        """Per camera: ``sensor`` (frame stamp -> override), ``published`` (frame
        published -> override: only frames whose ``camera_info`` was recorded), both
        lists of ms; ``unanswered`` (tracked frames no recorded override reached: the
        last ones before the recording stopped, or a decision that never came);
        ``tracked`` (frames its tracker published skeletons for) and ``frames`` (frames
        whose ``camera_info`` was recorded). Frames stamped in [``since_ns``,
        ``until_ns``) only, if given."""

        def inside(stamp: int) -> bool:
            return (since_ns is None or stamp >= since_ns) and (
                until_ns is None or stamp < until_ns
            )

        out: dict[str, dict[str, Any]] = {}
        for source, frames in sorted(self.frames.items()):
            cam = self.camera(source)
            pub = self.published.get(cam, {})
            got = out.setdefault(
                cam,
                {
                    "sensor": [],
                    "published": [],
                    "unanswered": 0,
                    "tracked": 0,
                    "frames": sum(1 for s in pub if inside(s)),
                },
            )
            for stamp, _ in frames:
                if not inside(stamp):
                    continue
                got["tracked"] += 1
                answer = self.first_override_ns(stamp)
                if answer is None:
                    got["unanswered"] += 1
                    continue
                got["sensor"].append((answer - stamp) / 1e6)
                if stamp in pub:
                    got["published"].append((answer - pub[stamp]) / 1e6)
        return out

    def report_entries(self) -> dict[str, list[float]]:
        """The report's ``latency_ms`` series: per camera, from the sensor stamp and
        from the frame's publication."""
        out = {}
        for cam, got in self.per_camera_ms().items():
            if got["sensor"]:
                out[f"depth frame -> override, {cam} (sensor stamp -> recorder)"] = got["sensor"]
            if got["published"]:
                out[f"depth frame -> override, {cam} (published -> recorder)"] = got["published"]
        return out
