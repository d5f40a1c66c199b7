"""Overload: a publisher flooding the cell's keys at 10x their rate, and oversized
payloads (issue 12).

A one-host cell (router, simulator, safety supervisor, skeleton tracker, each its
own process) runs a baseline, then a flood from another process: every ground-truth
skeleton message (the supervisor's input), joint state and depth frame is
published nine more times as it arrives (the same bytes: a looping bridge or a
duplicated driver), and during the flood oversized payloads are sent: a 50 MB frame
on the camera key and skeleton messages of thousands of people on the supervisor's
key, with blocking congestion control so none is lost on the way.

The person stands in the supervisor's slow band (``zones`` mode: a fixed scale), so
what the supervisor allows is the same with and without the flood unless it decides
on something else. Asserted: overrides kept flowing with no gap longer than 1 s and
the supervisor kept deciding on fresh inputs; it never allowed more than without the
flood; each service process's memory grew by less than 100 MB; every oversized
payload was refused before decoding and counted with its reason in the heartbeats.
Printed: the skeleton -> override latency with and without the flood and their
ratio, the memory before and after, and the counts.

Run as a module (``python -m tests.faults.test_overload flood ...``) it is the
flooding process.
"""

from __future__ import annotations

import argparse
import faulthandler
import json
import re
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import psutil
import pytest
import zenoh

from bus import BusConfig, RawSample, ZenohBus
from bus.codec import Codec, encoding_for
from bus.config import SHM_THRESHOLD_B
from bus.messages import Heartbeat, Person, RawImage, SkeletonJoint, Skeletons, SpeedOverride
from bus.zenoh_bus import zenoh_config
from configs import CONFIGS_DIR
from kinematics.body import standing_pose
from sensors.camera_frames import frame_messages
from sensors.pinhole import Intrinsics
from services.launcher import wait_for_endpoint
from services.runtime import Inbox

from ..cells import cell_toml
from ..conftest import REPO_ROOT, copy_robot, launched_cell, wait_until

# A whole cell judged on its story or timing: not beside other tests (make test).
pytestmark = pytest.mark.alone

CELL = "ovl"
FACTOR = 10
#: A 50 MB payload on the camera key: a valid depth image, 5000 x 5000 16UC1 (its
#: protobuf is just over 50,000,000 B, over the 40 MiB limit).
BIG_FRAME_SIDE = 5000
BIG_FRAMES = 3
#: Skeleton messages of this many people (about 12 MB each).
HUGE_PEOPLE = 5000
HUGE_SKELETONS = 3
MEMORY_BOUND_B = 100 * 2**20
SLOW_SCALE = 0.25  # the zones slow band's scale in the test's safety config
WATCHED = ("sim", "safety", "skeleton", "router_a")
SKELETONS, DEPTH, JOINTS = "sim/truth/skeletons", "camera/front/depth", "robot/joint_state"
#: What a flooder run sent: copies relayed per key, and [count, bytes] of the
#: oversized payloads per stream.
Sent = dict[str, dict[str, Any]]


# --- the flooding process -----------------------------------------------------------
class _Stamped(msgspec.Struct):
    stamp_ns: int


def _huge_skeletons(stamp_ns: int) -> Skeletons:
    """A valid skeleton message of :data:`HUGE_PEOPLE` people standing where the real one
    does."""
    joints = tuple(
        SkeletonJoint(name=n, position_m=(float(p[0]) + 1.3, float(p[1]), float(p[2])))  # type: ignore[arg-type]
        for n, p in standing_pose().items()
    )
    return Skeletons(
        stamp_ns=stamp_ns,
        frame_id="base",
        people=tuple(Person(track_id=i, joints=joints) for i in range(HUGE_PEOPLE)),
        source="sim",  # as the simulator's own: a new source would be held (and stale) for good
    )


def flood_main(argv: list[str]) -> int:
    """Flood ``--keys`` x ``--factor`` for ``--seconds``; send the oversized payloads
    ``--oversized-at`` seconds in; print what was sent as JSON."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--endpoint", required=True)
    ap.add_argument("--seconds", type=float, required=True)
    ap.add_argument("--factor", type=int, default=FACTOR)
    ap.add_argument("--oversized-at", type=float, default=-1.0)
    ap.add_argument("--skeletons", required=True)
    ap.add_argument("--depth", required=True)
    ap.add_argument("--joints", required=True)
    args = ap.parse_args(argv)
    faulthandler.dump_traceback_later(args.seconds + 30, exit=True)  # never hang the test
    bus = ZenohBus(BusConfig(mode="peer", connect=(args.endpoint,), listen=()), CELL)
    bus.wait_connected(10.0)
    stamp_of = msgspec.json.Decoder(_Stamped)
    last: dict[str, int] = {}
    sent: dict[str, int] = {}
    lock = threading.Lock()

    stopping = threading.Event()

    def relay(s: RawSample) -> None:
        if stopping.is_set():
            return
        stamp = stamp_of.decode(s.payload).stamp_ns
        with lock:
            if stamp <= last.get(s.key, -1):
                return  # one of ours
            last[s.key] = stamp
            sent[s.key] = sent.get(s.key, 0) + args.factor - 1
        for _ in range(args.factor - 1):
            bus.publish_raw(s.key, s.payload, s.encoding)

    subs = [bus.subscribe_raw(bus.key(k), relay) for k in (args.skeletons, args.depth, args.joints)]
    oversized: dict[str, list[int]] = {}
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < args.seconds:
            if (
                not oversized
                and args.oversized_at >= 0
                and time.monotonic() - t0 >= args.oversized_at
            ):
                # From a session of its own: a blocking put must not hold up the relay.
                own = ZenohBus(BusConfig(mode="peer", connect=(args.endpoint,), listen=()), CELL)
                own.wait_connected(10.0)
                oversized = _send_oversized(own, args.depth, args.skeletons)
                own.close()
            time.sleep(0.05)
    finally:
        stopping.set()
        for sub in subs:
            sub.close()
        time.sleep(0.2)  # let a relay in progress finish before the publishers go
        bus.close()
    with lock:
        print(json.dumps({"relayed": sent, "oversized": oversized}))
    return 0


def _send_oversized(bus: ZenohBus, depth_key: str, skeletons_key: str) -> dict[str, list[int]]:
    """Publish the 50 MB frames and the huge skeleton messages, blocking rather than
    dropping under congestion so that each one reaches its subscribers."""
    codec = Codec()
    side = BIG_FRAME_SIDE
    k = Intrinsics(width=side, height=side, fx=500.0, fy=500.0, cx=side / 2, cy=side / 2)
    zeros = np.zeros((side, side), dtype=np.uint16)
    _, image = frame_messages("front", time.time_ns(), zeros, k, None, None)[0]
    sent: dict[str, list[int]] = {}
    for key, payload, n, enc in (
        (depth_key, codec.encode(image), BIG_FRAMES, encoding_for(RawImage)),
        (skeletons_key, codec.encode(_huge_skeletons(time.time_ns())), HUGE_SKELETONS,
         encoding_for(Skeletons)),
    ):  # fmt: skip
        pub = bus.session.declare_publisher(
            bus.key(key),
            encoding=zenoh.Encoding(enc),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        for _ in range(n):
            pub.put(payload)
        pub.undeclare()
        sent[key] = [n, len(payload)]
    return sent


# --- the test -----------------------------------------------------------------------
def _cell(folder: Path, endpoint: str) -> Path:
    copy_robot(folder)
    safety = (CONFIGS_DIR / "safety.toml").read_text()
    assert 'mode = "ssm"' in safety
    (folder / "safety.toml").write_text(safety.replace('mode = "ssm"', 'mode = "zones"'))
    cam = """
name = "front"
look_from_m = [-0.8, 0.0, 1.6]
look_at_m = [2.0, 0.0, 0.9]
depth = { width = 320, height = 240, fx = 290.0, fy = 290.0, cx = 159.5, cy = 119.5 }
"""
    path = folder / "cell.toml"
    services = {
        "sim": f"""
            robot = "robots/arm.toml"
            cycle = false                  # the robot holds still: the slow band's scale is fixed
            [[services.sim.people]]        # stands in the slow band, 0.7 m from the arm
            start_xy_m = [1.3, 0.0]
            end_xy_m = [1.3, 0.0]
            [[services.sim.cameras]]
            render_rgb = false
            fps = 15.0
            {cam}
        """,
        "safety": """
            kind = "safety_supervisor"
            robot = "robots/arm.toml"
            skeletons_stream = "sim/truth/skeletons"
        """,
        "skeleton": f"""
            robot = "robots/arm.toml"
            frame_guard = {{ max_identical_frames = -1 }}   # a still simulated scene repeats frames
            [services.skeleton.camera]
            {cam}
        """,
    }
    path.write_text(cell_toml(CELL, endpoint, services, heartbeat_period_s=0.2))
    return path


@dataclass
class Seen:
    lock: threading.Lock = field(default_factory=threading.Lock)
    overrides: list[tuple[int, SpeedOverride]] = field(default_factory=list)
    beats: dict[str, Heartbeat] = field(default_factory=dict)

    def attach(self, bus: ZenohBus) -> None:
        def on_override(_k: str, m: SpeedOverride) -> None:
            with self.lock:
                self.overrides.append((time.time_ns(), m))

        def on_beat(_k: str, hb: Heartbeat) -> None:
            with self.lock:
                self.beats[hb.service] = hb

        bus.subscribe(bus.key("safety/speed_override"), SpeedOverride, on_override)
        bus.subscribe(bus.key("health/*"), Heartbeat, on_beat)

    def between(self, a_ns: int, b_ns: int) -> list[tuple[int, SpeedOverride]]:
        with self.lock:
            return [(t, m) for t, m in self.overrides if a_ns <= t < b_ns]


def _rss(pids: dict[str, int]) -> dict[str, int]:
    return {name: psutil.Process(pid).memory_info().rss for name, pid in pids.items()}


@dataclass(frozen=True)
class Phase:
    name: str
    decisions: int
    latency_ms: np.ndarray  # per skeleton message: first override on it, received - stamp
    max_gap_s: float  # longest time between two overrides received
    max_fresh_gap_s: float  # longest time between two decisions on fresh inputs
    max_scale: float
    stale_stops: int


def _phase(name: str, rows: list[tuple[int, SpeedOverride]]) -> Phase:
    first: dict[int, int] = {}
    for t, m in rows:
        if m.skeletons_stamp_ns is not None and m.skeletons_stamp_ns not in first:
            first[m.skeletons_stamp_ns] = t
    latency = np.array([(t - s) / 1e6 for s, t in first.items()])
    times = np.array([t for t, _ in rows]) / 1e9
    fresh = np.array([t for t, m in rows if "stale" not in m.reason]) / 1e9
    return Phase(
        name=name,
        decisions=len(rows),
        latency_ms=latency,
        max_gap_s=float(np.diff(times).max()) if len(times) > 1 else float("inf"),
        max_fresh_gap_s=float(np.diff(fresh).max()) if len(fresh) > 1 else float("inf"),
        max_scale=max(m.scale for _, m in rows),
        stale_stops=sum(1 for _, m in rows if "stale" in m.reason),
    )


def _print_phase(p: Phase) -> None:
    lat = p.latency_ms
    print(
        f"  {p.name:<8} {p.decisions:6d} overrides, skeleton->override latency"
        f" p50 {np.percentile(lat, 50):6.2f} ms  p99 {np.percentile(lat, 99):7.2f} ms"
        f"  max {lat.max():7.2f} ms ({len(lat)} skeleton messages);"
        f" longest gap {p.max_gap_s * 1e3:.0f} ms; stale stops {p.stale_stops};"
        f" max scale {p.max_scale:.2f}"
    )


def test_the_inbox_holds_a_bounded_number_of_bytes_and_counts_what_it_drops() -> None:
    """Large frames queue up to the byte bound, oldest dropped first (never a key's
    newest), each drop counted under its key; small messages are untouched."""
    box = Inbox(depth=100, max_bytes=1000)

    def raw(n: int, tag: int) -> RawSample:
        return RawSample(key="k", payload=bytes([tag]) * n, encoding="", received_ns=tag)

    for tag in range(5):
        box.put("cam/a", raw(300, tag))  # 1500 B offered, 900 B kept
    box.put("small", Skeletons(stamp_ns=1, frame_id="base", people=()))  # 0 B counted
    box.put("cam/b", raw(600, 9))  # over again: the oldest of cam/a go
    assert box.bytes <= 1000
    assert box.dropped() == {"cam/a": 4}
    got = [box.get(0.0) for _ in range(len(box))]
    assert [(k, getattr(v, "received_ns", None)) for k, v in got if k != "small"] == [
        ("cam/a", 4),
        ("cam/b", 9),
    ]
    assert box.bytes == 0
    # One frame over the bound on its own is still delivered: the newest of its key.
    box.put("cam/a", raw(5000, 7))
    assert len(box) == 1 and box.dropped() == {"cam/a": 4}


def test_payloads_over_their_type_limit_are_refused_before_decoding_and_counted(
    port: int,
) -> None:
    """The bus-level guard on its own: typed and raw subscriptions, default and configured
    limits (a payload that is not even JSON shows that nothing decoded it)."""
    endpoint = f"tcp/127.0.0.1:{port}"
    limits = {"hricell.Skeletons": 1000, "*": 2000}
    router = ZenohBus(BusConfig(mode="router", listen=(endpoint,), connect=()), CELL)
    client = BusConfig(mode="client", connect=(endpoint,), listen=())
    sub = ZenohBus(msgspec.structs.replace(client, max_payload_bytes=limits), CELL)
    pub = ZenohBus(client, CELL)
    try:
        typed: list[Skeletons] = []
        raw: list[RawSample] = []
        key = sub.key(SKELETONS)
        sub.subscribe(key, Skeletons, lambda _k, m: typed.append(m))
        sub.subscribe_raw(sub.key("ar/parts"), raw.append)
        assert sub.wait_connected(10) and pub.wait_connected(10)
        small = Codec().encode(Skeletons(stamp_ns=1, frame_id="base", people=()))
        enc, parts_enc = encoding_for(Skeletons), "application/json;hricell.ArParts"

        def both_pass(n: int) -> bool:
            """Publish a small payload on each until ``n`` of each have arrived."""
            if len(typed) < n:
                pub.publish_raw(key, small, enc)
            if len(raw) < n:
                pub.publish_raw(sub.key("ar/parts"), b"{}", parts_enc)
            time.sleep(0.05)
            return len(typed) >= n and len(raw) >= n

        wait_until(lambda: both_pass(1), 10, "the routes between the sessions")
        n = len(typed), len(raw)
        pub.publish_raw(key, b"x" * 1001, enc)  # over the configured limit: never decoded
        pub.publish_raw(sub.key("ar/parts"), b"y" * 2001, parts_enc)
        wait_until(lambda: both_pass(max(n) + 1), 10, "the payloads after the oversized ones")
        assert sub.rejects.counts() == {key: 1, sub.key("ar/parts"): 1}
        assert (
            sub.rejects.last_reason(key)
            == "payload 1001 B > 1000 B, the limit for hricell.Skeletons"
        )
        assert "payload 2001 B > 2000 B" in (sub.rejects.last_reason(sub.key("ar/parts")) or "")
        assert {m.stamp_ns for m in typed} == {1} and {r.payload for r in raw} == {b"{}"}
        # The override streams go first and are never queued behind anything else.
        for stream, priority in (
            ("safety/speed_override", zenoh.Priority.REAL_TIME),
            ("robot/driver/override", zenoh.Priority.REAL_TIME),
            ("robot/joint_state", zenoh.Priority.INTERACTIVE_HIGH),
            (DEPTH, zenoh.Priority.DATA),
        ):
            declared, _ = pub._declare_publisher(pub.key(stream), "application/json")
            assert declared.priority == priority, stream
            assert declared.congestion_control == zenoh.CongestionControl.DROP, stream
    finally:
        for b in (pub, sub, router):
            b.close()
    defaults = BusConfig()
    assert defaults.payload_limit_bytes("hricell.Skeletons") == 512 << 10
    assert defaults.payload_limit_bytes("foxglove.RawImage") == 40 << 20
    assert defaults.payload_limit_bytes("hricell.Heartbeat") == 1 << 20
    assert defaults.zenoh_json5()["transport/link/rx/max_message_size"] == str(80 << 20)
    # zenoh takes the shared-memory threshold (a wrong path would be refused here)
    shm = json.loads(zenoh_config(defaults).get_json("transport/shared_memory"))
    assert shm["transport_optimization"]["message_size_threshold"] == SHM_THRESHOLD_B
    with pytest.raises(ValueError, match=r"unknown schema 'hricell\.Skeleton'"):
        BusConfig(max_payload_bytes={"hricell.Skeleton": 10})


def _run_flooder(endpoint: str, seconds: float, factor: int, oversized_at_s: float) -> Sent:
    cmd = [
        sys.executable, "-m", "tests.faults.test_overload", "flood", "--endpoint", endpoint,
        "--seconds", str(seconds), "--factor", str(factor), "--oversized-at", str(oversized_at_s),
        "--skeletons", SKELETONS, "--depth", DEPTH, "--joints", JOINTS,
    ]  # fmt: skip
    done = subprocess.run(cmd, cwd=REPO_ROOT, capture_output=True, timeout=seconds + 60)
    assert done.returncode == 0, done.stderr.decode()[-3000:]
    sent: Sent = json.loads(done.stdout.decode().strip().splitlines()[-1])
    return sent


@pytest.mark.timeout(150)
def test_a_flood_and_oversized_payloads_leave_the_safety_path_deciding_on_fresh_data(
    tmp_path: Path, port: int, client_bus: Callable[..., ZenohBus]
) -> None:
    endpoint = f"tcp/127.0.0.1:{port}"
    cfg = _cell(tmp_path, endpoint)
    with launched_cell(cfg, tmp_path / "logs"):
        assert wait_for_endpoint(endpoint, timeout_s=30), "the router never listened"
        bus = client_bus(CELL, endpoint, mode="client")
        seen = Seen()
        seen.attach(bus)
        wait_until(lambda: set(WATCHED) <= set(seen.beats), 60, "every service's heartbeat")

        def settled() -> bool:
            with seen.lock:
                last = seen.overrides[-50:]
            return len(last) == 50 and all(not m.stop and m.scale == SLOW_SCALE for _, m in last)

        wait_until(settled, 60, "the supervisor holding the slow band's scale")
        pids = {n: seen.beats[n].pid for n in WATCHED}
        marks = [time.time_ns()]
        time.sleep(5.0)  # the baseline
        rss_before = _rss(pids)
        marks.append(time.time_ns())
        flooded = _run_flooder(endpoint, 8.0, FACTOR, -1.0)
        marks.append(time.time_ns())
        time.sleep(0.5)  # the last heartbeats of the flood
        rejected_before = {n: dict(seen.beats[n].rejected) for n in WATCHED}
        marks.append(time.time_ns())
        oversized = _run_flooder(endpoint, 4.0, 1, 0.5)["oversized"]
        marks.append(time.time_ns())
        time.sleep(2.0)
        rss_after = _rss(pids)
        with seen.lock:
            beats = dict(seen.beats)
        marks.append(time.time_ns())
    spans = ((0, 1), (1, 2), (3, 4), (4, 5))
    phases = [
        _phase(name, seen.between(marks[a], marks[b]))
        for name, (a, b) in zip(("baseline", "flood", "oversized", "after"), spans, strict=True)
    ]
    base, flood = phases[0], phases[1]
    print(f"\noverload (x{FACTOR} flood of {SKELETONS}, {JOINTS}, {DEPTH}; then oversized):")
    for p in phases:
        _print_phase(p)
    ratio = np.percentile(flood.latency_ms, 50) / np.percentile(base.latency_ms, 50)
    ratio99 = np.percentile(flood.latency_ms, 99) / np.percentile(base.latency_ms, 99)
    print(f"  latency ratio flood/baseline: p50 {ratio:.2f}, p99 {ratio99:.2f}")
    print(f"  relayed copies: {flooded['relayed']}")
    print(f"  oversized sent [count, bytes each]: {oversized}")
    for n in WATCHED:
        hb = beats[n]
        print(
            f"  {n:<9} RSS {rss_before[n] / 2**20:7.1f} MB -> {rss_after[n] / 2**20:7.1f} MB;"
            f" rejected {hb.rejected}; dropped stale {hb.dropped_stale}; {hb.status} {hb.detail}"
        )
    # The safety path kept deciding, on fresh inputs, and never allowed more.
    for p in phases:
        assert p.max_gap_s <= 1.0, f"{p.name}: no override for {p.max_gap_s:.2f} s"
        assert p.max_fresh_gap_s <= 1.0, (
            f"{p.name}: no fresh decision for {p.max_fresh_gap_s:.2f} s"
        )
        assert p.max_scale <= base.max_scale, f"{p.name}: allowed {p.max_scale} > {base.max_scale}"
    assert base.max_scale == SLOW_SCALE
    # Memory stayed bounded.
    for n in WATCHED:
        grew = rss_after[n] - rss_before[n]
        assert grew < MEMORY_BOUND_B, f"{n} grew by {grew / 2**20:.0f} MB"
    # Every oversized payload refused and counted by the service that subscribes to it.
    for service, key in (("safety", SKELETONS), ("skeleton", DEPTH)):
        full = f"hricell/{CELL}/{key}"
        n = oversized[key][0]
        got = beats[service].rejected.get(full, 0) - rejected_before[service].get(full, 0)
        assert got == n, f"{service}: {got} of {n} oversized payloads on {key} counted"
    log = (tmp_path / "logs/skeleton.log").read_text()
    assert re.search(r"payload 5000\d{4} B > 41943040 B", log), "no reason logged"


if __name__ == "__main__":
    if sys.argv[1:2] == ["flood"]:
        raise SystemExit(flood_main(sys.argv[2:]))
    raise SystemExit(f"usage: {sys.argv[0]} flood ...")
