"""The pipeline benchmark's end of the bus: it plays the cameras and the robot's
encoders and records what comes back.

Depth frames go out at the camera rate, every camera's frame of one instant with
the same stamp (synchronised cameras), the stamp being the wall clock just before
the first of them is published. Joint states (the robot at home) go out at 125 Hz.
Speed overrides, skeleton messages and heartbeats are recorded raw with their
arrival time (the zenoh callback does nothing else) and decoded afterwards.
"""

from __future__ import annotations

import bisect
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from bus import BaseBus, Codec, RawSample
from bus.codec import encoding_for
from bus.messages import Heartbeat, JointState, RawImage, Skeletons, SpeedOverride
from tools.bench.pipeline_frames import FPS, FrameSet

__all__ = ["PointResult", "Probe"]

JOINT_STATE_PERIOD_S = 0.008


@dataclass
class PointResult:
    """What one scale point measured.

    Attributes:
        people: People in the scene.
        cameras: Camera names published.
        stamps: Frame instants published in the measured window (ns, wall clock).
        latency_ms: Per instant: depth frames published -> the first speed override
            received that used them or newer ones (``skeletons_stamp_ns`` at least
            the instant's stamp); NaN if none came.
        skeleton_ms: Per skeleton message of a measured instant: frame published ->
            skeleton message received.
        supervisor_ms: Per instant every tracker processed: the last of its skeleton
            messages received -> its override received.
        processed: Per camera, measured instants its tracker published skeletons for.
        people_seen: Mean people per skeleton message.
        late_publishes: Frame instants the player published more than 5 ms late.
        inbox_dropped: Per camera, frames its tracker's inbox dropped (a newer one
            came while it was busy) over the measured window, from its heartbeats
            (which come every 0.5 s, so the window's edges are approximate); the
            other untracked frames never reached the inbox in time.
        busy: Per process (the services, and ``player`` for this one), CPU seconds
            per wall second over the point (warm-up included): near 1 a
            single-threaded service has no time to spare.
    """

    people: int
    cameras: tuple[str, ...]
    stamps: list[int] = field(default_factory=list)
    latency_ms: list[float] = field(default_factory=list)
    skeleton_ms: list[float] = field(default_factory=list)
    supervisor_ms: list[float] = field(default_factory=list)
    processed: dict[str, int] = field(default_factory=dict)
    people_seen: float = 0.0
    late_publishes: int = 0
    inbox_dropped: dict[str, int] = field(default_factory=dict)
    busy: dict[str, float] = field(default_factory=dict)

    @property
    def dropped(self) -> int:
        """Frames published but not processed, summed over the trackers."""
        return sum(len(self.stamps) - n for n in self.processed.values())

    def latencies(self) -> list[float]:
        """The finite latencies, sorted (an instant with no override counts as inf)."""
        return sorted(x if np.isfinite(x) else float("inf") for x in self.latency_ms)


class Probe:
    """The bench's session on the cell's bus.

    Args:
        bus: A session joined to the cell.
        frames_for: Camera name -> tracker (source) name.
    """

    def __init__(self, bus: BaseBus, frames_for: dict[str, str]) -> None:
        self.bus = bus
        self.codec = Codec()
        self.sources = frames_for
        self._lock = threading.Lock()
        self._overrides: list[tuple[int, bytes]] = []
        self._skeletons: list[tuple[int, bytes]] = []
        self.heartbeats: dict[str, Heartbeat] = {}
        self._inbox_seen: dict[str, dict[str, int]] = {}
        self._stop = threading.Event()
        self._depth_keys = {c: bus.key(f"camera/{c}/depth") for c in frames_for}
        self._depth_encoding = encoding_for(RawImage)
        bus.subscribe_raw(bus.key("safety/speed_override"), self._on_override)
        bus.subscribe_raw(bus.key("human/skeletons"), self._on_skeletons)
        bus.subscribe(bus.key("health/*"), Heartbeat, self._on_heartbeat)
        self._joints: threading.Thread | None = None

    def _on_override(self, s: RawSample) -> None:
        with self._lock:
            self._overrides.append((s.received_ns, s.payload))

    def _on_skeletons(self, s: RawSample) -> None:
        with self._lock:
            self._skeletons.append((s.received_ns, s.payload))

    def _on_heartbeat(self, _key: str, hb: Heartbeat) -> None:
        self.heartbeats[hb.service] = hb
        # Cumulative counts; beats sent while the node is busy carry none, so keep the most.
        with self._lock:
            held = self._inbox_seen.setdefault(hb.service, {})
            for key, n in hb.dropped_stale.items():
                held[key] = max(held.get(key, 0), n)

    def start_joint_states(self, names: tuple[str, ...], q_rad: tuple[float, ...]) -> None:
        """Publish the robot standing at ``q_rad`` at 125 Hz, freshly stamped, until closed."""
        key = self.bus.key("robot/joint_state")

        def loop() -> None:
            zero = (0.0,) * len(q_rad)
            while not self._stop.wait(JOINT_STATE_PERIOD_S):
                js = JointState(
                    stamp_ns=time.time_ns(), names=names, position_rad=q_rad, velocity_rad_s=zero
                )
                self.bus.publish(key, js)

        self._joints = threading.Thread(target=loop, name="bench-joint-states", daemon=True)
        self._joints.start()

    def close(self) -> None:
        """Stop the joint states."""
        self._stop.set()
        if self._joints is not None:
            self._joints.join(timeout=2.0)

    def wait_for(self, services: tuple[str, ...], timeout_s: float) -> None:
        """Wait until every service in ``services`` has sent a heartbeat."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(s in self.heartbeats for s in services):
                return
            time.sleep(0.1)
        missing = [s for s in services if s not in self.heartbeats]
        raise RuntimeError(f"no heartbeat within {timeout_s:.0f} s from {', '.join(missing)}")

    def prime(
        self, frames: FrameSet, cameras: tuple[str, ...], seconds: float, limit_s: float
    ) -> None:
        """Play ``frames`` for ``seconds``, then on until every service's heartbeat says
        ``ok`` (the trackers have learnt the background, the supervisor has decided on
        fresh inputs and so run every kernel), at most ``limit_s`` in all."""
        self.play(frames, cameras, seconds, 0.0, settle_s=0.0)
        deadline = time.monotonic() + limit_s - seconds
        k = round(seconds * FPS)
        while not all(hb.status == "ok" for hb in self.heartbeats.values()):
            if time.monotonic() > deadline:
                bad = {s: hb.detail for s, hb in self.heartbeats.items() if hb.status != "ok"}
                raise RuntimeError(f"the cell is not ok after {limit_s:.0f} s of frames: {bad}")
            self.play(frames, cameras, 0.5, 0.0, settle_s=0.0, first=k)
            k += round(0.5 * FPS)

    def play(
        self,
        frames: FrameSet,
        cameras: tuple[str, ...],
        warm_s: float,
        measure_s: float,
        settle_s: float = 0.5,
        first: int = 0,
    ) -> PointResult:
        """Publish ``frames`` of ``cameras`` (from frame ``first`` on) at the camera rate
        for ``warm_s`` (not measured: tracks forming) then ``measure_s``; the results."""
        with self._lock:
            self._overrides.clear()
            self._skeletons.clear()
        period = 1.0 / FPS
        n_warm, n_total = round(warm_s * FPS), round((warm_s + measure_s) * FPS)
        measured: list[int] = []
        late = 0
        before: dict[str, int] = self._inbox_drops(cameras)
        t_next = time.perf_counter()
        for k in range(n_total):
            delay = t_next - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif -delay > 0.005:
                late += 1
            stamp = time.time_ns()
            for cam in cameras:
                payload = frames.payload(cam, first + k, stamp)
                self.bus.publish_raw(self._depth_keys[cam], payload, self._depth_encoding)
            if k == n_warm:
                before = self._inbox_drops(cameras)
            if k >= n_warm:
                measured.append(stamp)
            # A late frame does not make the next ones come in a burst (a camera has a clock).
            t_next = max(t_next + period, time.perf_counter() - period)
        time.sleep(settle_s)
        with self._lock:
            overrides = list(self._overrides)
            skeletons = list(self._skeletons)
        result = self._analyse(frames.people, cameras, measured, overrides, skeletons)
        result.late_publishes = late
        after = self._inbox_drops(cameras)
        result.inbox_dropped = {c: after[c] - before[c] for c in cameras}
        return result

    def _inbox_drops(self, cameras: tuple[str, ...]) -> dict[str, int]:
        """Per camera: depth frames its tracker's inbox has dropped so far."""
        out = {}
        for cam in cameras:
            with self._lock:
                drops = dict(self._inbox_seen.get(self.sources[cam], {}))
            out[cam] = sum(n for k, n in drops.items() if k.endswith(f"camera/{cam}/depth"))
        return out

    def _analyse(
        self,
        people: int,
        cameras: tuple[str, ...],
        stamps: list[int],
        overrides: list[tuple[int, bytes]],
        skeletons: list[tuple[int, bytes]],
    ) -> PointResult:
        res = PointResult(people=people, cameras=cameras, stamps=stamps)
        wanted = set(stamps)
        # The first override (in arrival order) whose skeleton stamp reached each instant.
        arrivals: list[int] = []
        reached: list[int] = []
        top = -1
        for recv, payload in overrides:
            m = self.codec.decode(payload, SpeedOverride)
            top = max(top, m.skeletons_stamp_ns or -1)
            arrivals.append(recv)
            reached.append(top)
        first_override: dict[int, int] = {}
        for s in stamps:
            i = bisect.bisect_left(reached, s)
            if i < len(reached):
                first_override[s] = arrivals[i]
            res.latency_ms.append((arrivals[i] - s) / 1e6 if i < len(reached) else float("nan"))
        sources = {self.sources[c]: c for c in cameras}
        seen: dict[int, dict[str, int]] = {}
        counts: list[int] = []
        for recv, payload in skeletons:
            sk = self.codec.decode(payload, Skeletons)
            if sk.source not in sources or sk.stamp_ns not in wanted:
                continue
            seen.setdefault(sk.stamp_ns, {})[sk.source] = recv
            res.skeleton_ms.append((recv - sk.stamp_ns) / 1e6)
            counts.append(len(sk.people))
        res.processed = {
            c: sum(1 for s in stamps if self.sources[c] in seen.get(s, {})) for c in cameras
        }
        for s in stamps:
            got = seen.get(s, {})
            if len(got) == len(cameras) and s in first_override:
                res.supervisor_ms.append((first_override[s] - max(got.values())) / 1e6)
        res.people_seen = float(np.mean(counts)) if counts else 0.0
        return res
