"""Fuzzed payloads to every subscriber of every service: nothing crashes, every payload
is accounted for (rejected with a reason, or handled), payloads no schema accepts are
all rejected, the heartbeat carries the counts, and the safety supervisor never
publishes a speed override above what the valid inputs alone allow.

Then valid and bad payloads on odd keys that match each subscription (wildcards in a
name or the stream, 10,000-character, non-ASCII and control-character chunks, extra and
empty chunks) and on many distinct keys: nothing crashes, every delivery is rejected
with a reason or handled, nothing is published on a wildcard key or in answer to an
input on one, and the heartbeat stays small however many keys were rejected.

``make test`` runs a few thousand payloads; ``make soak`` runs more than 100 000 and
prints the counts per service, mutation kind, rejection reason and subscription.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import os
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from bus import BusConfig, Codec
from bus.codec import encoding_for, json_encoding_for
from bus.mcap_writer import McapRecorder
from bus.messages import (
    ArParts,
    Heartbeat,
    JointState,
    Message,
    MotionBound,
    Skeletons,
    SpeedOverride,
)
from bus.rejects import MAX_KEYS, OTHER_KEYS
from configs import CONFIGS_DIR
from kinematics import load_robot_config
from safety import load_safety_config
from services.registry import KINDS, node_class_for
from services.runtime import ServiceContext
from services.safety_supervisor import SupervisorCore, SupervisorSettings

from ..conftest import write_kinect_v1
from .fuzz_harness import FuzzBus, Harness, concrete, distinct_keys, odd_keys, type_of, wild
from .fuzz_payloads import KINDS as MUTATIONS
from .fuzz_payloads import MUST_REJECT, STRUCTURAL, Payload, bad_payloads
from .fuzz_seeds import CAMERA, T_TEMPLATE, fresh_stamp, person, restamp, seed

CODEC = Codec()
#: Payloads per service, in batches of a valid message and bad ones made from it (400:
#: one hypothesis round of 20 batches).
FAST, SOAK = 400, 8_000
BATCH = 20
#: The supervisor's, in 100 Hz cycles of a valid skeleton and joint state and bad ones
#: (its overrides move only after 0.5 s of good inputs, so its run must last seconds).
SUPERVISOR_FAST = 2_500
#: Kinds that subscribe to nothing (they only publish), checked as such.
PUBLISH_ONLY = ("camera", "replay", "skeleton_player", "router")
#: Distinct keys each wildcard subscription gets bad payloads on (the first
#: LONG_KEYS of them 10,000 characters long): past the keys a reject counter counts
#: one by one, and in the soak past the 65,535 channels an MCAP recording can number.
DISTINCT_FAST, DISTINCT_SOAK, LONG_KEYS = MAX_KEYS + 22, 70_000, MAX_KEYS + 22
#: A heartbeat must stay well inside what every receiver accepts of one.
HEARTBEAT_MAX_B = BusConfig().payload_limit_bytes(Heartbeat.SCHEMA) // 8


def _settings(kind: str, tmp: Path) -> Any:
    """Settings of each kind for the fuzzed cell."""
    from services.ar_overlay.settings import ArOverlaySettings
    from services.arm_tracker.node import ArmTrackerServiceSettings
    from services.assembly.core import AssemblySettings
    from services.calibration.node import CalibrationSettings
    from services.camera.core import CameraSettings
    from services.event_handler.settings import EventHandlerSettings
    from services.foxglove.settings import FoxgloveSettings
    from services.health_monitor.core import HealthMonitorSettings
    from services.recorder.core import RecorderSettings
    from services.replay.core import ReplaySettings
    from services.robot.core import RobotSettings
    from services.router.node import RouterSettings
    from services.skeleton.node import SkeletonServiceSettings
    from services.skeleton_player.core import SkeletonPlayerSettings
    from services.viewer.core import ViewerSettings
    from sim.scene import ControllerSettings, SimSettings

    rec = tmp / "small.mcap"
    if kind in ("camera", "replay") and not rec.exists():
        r = McapRecorder(rec)
        from bus import RawSample

        for i in range(3):
            msg = seed(JointState, 1000 + i)
            r.write(RawSample("hricell/fz/robot/joint_state", CODEC.encode(msg), "", 1000 + i))
        r.close()
    table: dict[str, Callable[[], Any]] = {
        "health_monitor": lambda: HealthMonitorSettings(publish_period_s=0.05, expect=("fuzz",)),
        "recorder": lambda: RecorderSettings(out=str(tmp / "rec.mcap")),
        "replay": lambda: ReplaySettings(file=str(rec), rate=0),
        "camera": lambda: CameraSettings(source="replay", name="c", file=str(rec), rate=0),
        "sim": lambda: SimSettings(
            cameras=(),
            cycle=False,
            command_source="bus",
            controller=ControllerSettings(require_override=True),
        ),
        "calibration": lambda: CalibrationSettings(
            procedure="camera-robot", camera="c", out=str(tmp / "cal.toml"), every_s=0.0
        ),
        "arm_tracker": lambda: ArmTrackerServiceSettings(cameras=(CAMERA,)),
        "safety_supervisor": lambda: SupervisorSettings(config="safety.toml"),
        "event_handler": lambda: EventHandlerSettings(),
        "robot": lambda: RobotSettings(),
        "ar_overlay": lambda: ArOverlaySettings(
            camera=CAMERA,
            session_file=str(tmp / "session.json"),
            overlay_rate_hz=30.0,
            real_parts_period_s=1e-6,
        ),
        "assembly": lambda: AssemblySettings(start_after_s=0.0),
        "viewer": lambda: ViewerSettings(),
        "skeleton_player": lambda: SkeletonPlayerSettings(
            file=str(write_kinect_v1(tmp / "p.csv", frames=10)), rate=0
        ),
        "skeleton": lambda: SkeletonServiceSettings(camera=CAMERA),
        "router": lambda: RouterSettings(),
        # its inbox bounded (drops counted) by design; here every payload must arrive
        "foxglove": lambda: FoxgloveSettings(port=0, queue_depth=10_000),
    }
    return table[kind]()


def _build(kind: str, tmp: Path) -> Harness:
    bus = FuzzBus("fz")
    ctx = ServiceContext(
        cell_id="fz",
        instance=kind,
        kind=kind,
        host="h",
        settings=_settings(kind, tmp),
        heartbeat_period_s=0.05,
        queue_depth=10_000_000,  # nothing dropped: every payload reaches the handler
        config_dir=CONFIGS_DIR,
    )
    if kind == "sim":
        # The simulator subscribes in its own loop: callbacks act (or queue) at once.
        bus.direct |= {bus.key("safety/speed_override"), bus.key("robot/driver/command")}
    if kind == "calibration":
        bus.direct.add(bus.key("robot/joint_state"))  # into a deque the loop drains
    node = node_class_for(kind)(ctx, bus)
    idle: Callable[[], bool] = lambda: True  # noqa: E731
    if kind == "sim":
        idle = node.commands.empty
    if kind == "calibration":
        idle = lambda: not node._joints  # noqa: E731
    return Harness(node, bus, idle=idle)


@dataclass
class Report:
    """What one service made of its payloads, and of the odd keys per subscription."""

    kind: str
    sent: Counter[str] = field(default_factory=Counter)
    accepted: Counter[str] = field(default_factory=Counter)
    reasons: Counter[str] = field(default_factory=Counter)
    keys: int = 0
    keyspace: list[str] = field(default_factory=list)

    def line(self) -> str:
        bad = sum(v for k, v in self.sent.items() if k != "valid")
        structural = ", ".join(f"{k} {self.sent[k]}/{self.accepted[k]}" for k in STRUCTURAL)
        return "\n".join(
            [
                f"{self.kind:<18} {sum(self.sent.values()):>7} payloads on {self.keys} keys, "
                f"{bad} bad, {sum(self.reasons.values())} rejected: "
                + ", ".join(f"{r} {n}" for r, n in self.reasons.most_common())
                + (
                    f"; bad but decodable: {dict(self.accepted)}"
                    if any(k != "valid" for k in self.accepted)
                    else ""
                ),
                f"{'':<18} structural (sent/decoded): {structural}",
                *(f"{'':<18} {line}" for line in self.keyspace),
            ]
        )


def _targets(h: Harness) -> list[tuple[str, type[Message], bool]]:
    """(concrete key, message type, typed) of every subscription the node made."""
    out: list[tuple[str, type[Message], bool]] = []
    for expr, t in h.bus.typed:
        out.append((concrete(expr), t, True))
    for expr in h.bus.raw:
        key = concrete(expr)
        mt = type_of(key, None)
        assert mt is not None, f"{h.node.ctx.kind}: raw key {key} carries no known stream"
        out.append((key, mt, False))
    return out


def _send(h: Harness, key: str, p: Payload, t: int, valid: bool = False) -> None:
    h.send(key, dataclasses.replace(p, data=restamp(p.data, t)), valid)


def _feed(h: Harness, targets: list[tuple[str, type[Message], bool]], n: int) -> None:
    """Send ``n`` payloads in batches: a valid message, then bad ones made from it."""

    @settings(
        max_examples=max(1, n // BATCH),
        deadline=None,
        database=None,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(st.data())
    def batch(data: st.DataObject) -> None:
        key, mt, _typed = data.draw(st.sampled_from(targets))
        valid = seed(mt, T_TEMPLATE, data.draw(st.floats(0.0, 2 * math.pi)))
        now = fresh_stamp()
        _send(h, key, Payload("valid", "", CODEC.encode(valid), encoding_for(mt)), now, True)
        for _ in range(BATCH - 1):
            _send(h, key, data.draw(bad_payloads(valid)), now)
        h.drain()

    while sum(h.sent.values()) < n:
        batch()


def _subscriptions(h: Harness) -> list[tuple[str, type[Message]]]:
    """(key expression, message type) of every subscription the node made."""
    out = list(h.bus.typed)
    for expr in h.bus.raw:
        mt = type_of(concrete(expr), None)
        assert mt is not None
        out.append((expr, mt))
    return out


def _feed_keys(
    h: Harness,
    distinct: int,
    valid_of: Callable[[type[Message], int], Message] | None = None,
    on_valid: Callable[[bytes], None] = lambda _b: None,
) -> None:
    """A valid and a bad payload on every odd key of every subscription of the node, then
    a bad one on each of ``distinct`` distinct keys of every wildcard subscription.

    ``valid_of(type, stamp)`` makes the valid messages (default: the seeds);
    ``on_valid`` is told each one's bytes."""
    subs = _subscriptions(h)
    h.bus.phase = "keys"
    h.handled.clear()
    h.received_before = Counter(h.bus.received)

    @settings(
        max_examples=1,
        deadline=None,
        database=None,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(st.data())
    def cases(data: st.DataObject) -> None:
        n = 0
        for expr, mt in subs:
            template = seed(mt, T_TEMPLATE)
            for label, key in odd_keys(expr):
                now = fresh_stamp()
                msg = valid_of(mt, now) if valid_of is not None else seed(mt, now)
                b = CODEC.encode(msg)
                on_valid(b)
                h.send_key(expr, label, key, Payload("valid", "", b, encoding_for(mt)))
                # Each kind in turn (one example: hypothesis would draw its simplest).
                n += 1
                bad = data.draw(bad_payloads(template, (MUTATIONS[n % len(MUTATIONS)],)))
                h.send_key(expr, label, key, dataclasses.replace(bad, data=restamp(bad.data, now)))
            h.drain()

    cases()
    for expr, mt in subs:
        if not wild(expr):
            continue
        bad = Payload("missing_field", "$", b"{}", json_encoding_for(mt))
        for i, key in enumerate(distinct_keys(expr, distinct, LONG_KEYS)):
            h.send_key(expr, "distinct keys", key, bad)
            if i % 1000 == 999:
                h.drain()
    h.drain()
    h.bus.phase = ""


def _keyspace_lines(h: Harness) -> list[str]:
    """The report's lines on the odd keys, one per subscription."""
    bus = h.bus
    lines = []
    for expr, mt in _subscriptions(h):
        k = h.keyspace.get(expr)
        if k is None:
            continue
        how = "raw" if expr in bus.raw else "typed"
        stream = expr.split("/", 2)[2]
        rejected = bus.rejected.get(expr, Counter())
        n_keys = sum(len(v) for v in k.keys.values())
        lines.append(
            f"{stream} ({how} {mt.SCHEMA}): {n_keys} odd keys, {k.sent} payloads "
            f"({k.refused} refused by zenoh, {k.unmatched} matched nothing); received "
            f"{bus.received[expr] - h.received_before.get(expr, 0)}, handled {h.handled[expr]}, "
            f"rejected {sum(rejected.values())}"
            + (": " + ", ".join(f"{r} {n}" for r, n in rejected.most_common()) if rejected else "")
        )
    return lines


def _check(h: Harness, targets: list[tuple[str, type[Message], bool]]) -> Report:
    bus = h.bus
    kind = h.node.ctx.kind
    assert not bus.crashes, f"{kind} crashed:\n" + "\n".join(
        f"{c.key[:200]} {str(c.payload)[:500]}\n{c.error}" for c in bus.crashes[:3]
    )
    assert bus.callback_errors == 0
    assert not bus.violations, f"{kind}: {bus.violations[:5]}"
    for expr, _mt in _subscriptions(h):
        if expr in h.keyspace and expr not in bus.direct:
            # Every odd-key delivery was rejected (at decode or by the node) or handled.
            got = bus.received[expr] - h.received_before.get(expr, 0)
            done = h.handled[expr] + sum(bus.rejected.get(expr, Counter()).values())
            assert done >= got, (kind, expr, got, h.handled[expr], bus.rejected.get(expr))
    report = Report(kind, keys=len(targets), keyspace=_keyspace_lines(h))
    counts, by_reason = bus.rejects.counts(), bus.rejects.by_reason()
    for key, _mt, typed in targets:
        accepted = h.accepted_kinds.get(key, Counter())
        sent = h.sent[key]
        if typed:  # raw inputs all pass to the node, which decodes (and rejects) them
            report.accepted.update({k: v for k, v in accepted.items() if k != "valid"})
        rejected = counts.get(key, 0)
        reasons = by_reason.get(key, {})
        assert sum(reasons.values()) == rejected, (key, reasons, rejected)
        assert "no reason given" not in (bus.rejects.last_reason(key) or "")
        report.reasons.update(reasons)
        if typed:
            # Decoding rejects or passes each payload; the node may reject more.
            assert rejected >= sent - sum(accepted.values()), (key, sent, accepted, rejected)
            never = {k: v for k, v in accepted.items() if k in MUST_REJECT}
            assert not never, f"{kind} {key}: decoded payloads no schema accepts: {never}"
    for k, v in h.sent_kinds.items():
        report.sent[k] += v
    beat = h.heartbeat_after(0.06)
    assert beat.rejected == bus.rejects.counts(), "the heartbeat carries the reject counts"
    size = len(CODEC.encode(beat))
    assert size <= HEARTBEAT_MAX_B, f"{kind}: heartbeat of {size} B, {len(beat.rejected)} keys"
    return report


#: Kinds fuzzed by a test of their own: the ROS 2 bridge speaks zenoh's own session (its
#: discovery tokens, attachments, a publisher cache), which the in-memory bus here has
#: not; tests/services/test_ros2_bridge.py fuzzes its ROS side (any bytes on every
#: mapped topic) and its cell side (any valid message of each stream it takes), and
#: its launched cell counts a wrong type refused on a real session.
FUZZED_ELSEWHERE = ("ros2_bridge",)
SUBSCRIBERS = sorted(set(KINDS) - set(PUBLISH_ONLY) - {"safety_supervisor"} - set(FUZZED_ELSEWHERE))


def test_every_kind_is_fuzzed_or_publishes_only() -> None:
    fuzzed = set(SUBSCRIBERS) | set(PUBLISH_ONLY) | {"safety_supervisor"}
    assert fuzzed | set(FUZZED_ELSEWHERE) == set(KINDS)


@pytest.mark.parametrize("kind", PUBLISH_ONLY)
def test_publish_only_services_subscribe_to_nothing(kind: str, tmp_path: Path) -> None:
    h = _build(kind, tmp_path)
    h.start()
    try:
        assert h.bus.typed == [] and h.bus.raw == []
    finally:
        h.stop()


def _fuzz(kind: str, n: int, tmp: Path, distinct: int = DISTINCT_FAST) -> Report:
    h = _build(kind, tmp)
    h.start()
    try:
        targets = _targets(h)
        assert targets, f"{kind} subscribes to nothing"
        _feed(h, targets, n)
        _feed_keys(h, distinct)
        return _check(h, targets)
    finally:
        h.stop()
        if kind == "viewer":
            # meshcat leaks a zmq socket; collect it here, where its warning is ignored.
            h.node.vis.window.zmq_socket.close()  # type: ignore[attr-defined]
            gc.collect()


def _param(kind: str) -> Any:
    if kind != "viewer":
        return kind
    # meshcat imports pyzmq's deprecated ioloop and leaks a zmq socket: theirs, not ours.
    return pytest.param(
        kind,
        marks=[
            pytest.mark.filterwarnings("ignore::DeprecationWarning"),
            pytest.mark.filterwarnings("ignore::ResourceWarning"),
            pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning"),
        ],
    )


@pytest.mark.parametrize("kind", [_param(k) for k in SUBSCRIBERS])
def test_fuzzed_payloads_are_rejected_with_a_reason_and_nothing_crashes(
    kind: str, tmp_path: Path
) -> None:
    report = _fuzz(kind, FAST, tmp_path)
    print(report.line())
    assert sum(report.sent.values()) >= FAST


# --- the safety supervisor: its overrides never above the valid inputs' -----------------


class _LoggingCore:
    """The supervisor's core, logging every call and result (for the twin to replay)."""

    def __init__(self, core: SupervisorCore) -> None:
        self._core = core
        self.calls: list[tuple[str, Message | None, int, SpeedOverride | None]] = []
        self._lock = threading.Lock()

    def on_skeletons(self, msg: Skeletons, now_ns: int) -> SpeedOverride:
        out = self._core.on_skeletons(msg, now_ns)
        with self._lock:
            self.calls.append(("skeletons", msg, now_ns, out))
        return out

    def on_joint_state(self, msg: JointState, now_ns: int) -> None:
        self._core.on_joint_state(msg, now_ns)
        with self._lock:
            self.calls.append(("joint_state", msg, now_ns, None))

    def on_motion_bound(self, msg: MotionBound, now_ns: int) -> None:
        self._core.on_motion_bound(msg, now_ns)
        with self._lock:
            self.calls.append(("motion_bound", msg, now_ns, None))

    def tick(self, now_ns: int) -> SpeedOverride:
        out = self._core.tick(now_ns)
        with self._lock:
            self.calls.append(("tick", None, now_ns, out))
        return out

    def status(self) -> tuple[str, str]:
        return self._core.status()

    def counts(self) -> dict[str, int]:
        return self._core.counts()


def _supervisor_twin_check(calls: list[Any], valid: set[bytes]) -> tuple[int, int, float]:
    """Replay the node's calls on a twin that sees only the valid inputs; every override
    published must be at or below the twin's. Returns (overrides, moving, max scale)."""
    twin = SupervisorCore(
        load_safety_config(CONFIGS_DIR / "safety.toml"),
        load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml"),
    )
    compared = moving = 0
    top = 0.0
    for what, msg, now, out in calls:
        is_valid = msg is not None and CODEC.encode(msg) in valid
        if what == "skeletons":
            ref = twin.on_skeletons(msg, now) if is_valid else twin.tick(now)
        elif what == "joint_state":
            if is_valid:
                twin.on_joint_state(msg, now)
            continue
        elif what == "motion_bound":
            if is_valid:
                twin.on_motion_bound(msg, now)
            continue
        else:
            ref = twin.tick(now)
        assert out is not None
        compared += 1
        moving += out.scale > 0
        top = max(top, out.scale)
        assert out.scale <= ref.scale + 1e-12, (
            f"override {out.scale} above the valid inputs' {ref.scale} at {now}: "
            f"{out.reason} / twin: {ref.reason}"
        )
    return compared, moving, top


def _fuzz_supervisor(n: int, bad_per_cycle: int) -> tuple[Report, tuple[int, int, float]]:
    bus = FuzzBus("fz")
    ctx = ServiceContext(
        cell_id="fz",
        instance="safety",
        kind="safety_supervisor",
        host="h",
        settings=SupervisorSettings(config="safety.toml"),
        heartbeat_period_s=0.05,
        queue_depth=10_000_000,
        config_dir=CONFIGS_DIR,
    )
    node = node_class_for("safety_supervisor")(ctx, bus)
    core = _LoggingCore(node.core)
    node.core = core
    h = Harness(node, bus)
    valid: set[bytes] = set()
    sk_key, js_key = bus.key("human/skeletons"), bus.key("robot/joint_state")
    mb_key = bus.key("robot/motion_bound")
    targets = [(sk_key, Skeletons, True), (js_key, JointState, True), (mb_key, MotionBound, True)]
    h.start()
    try:
        t0 = time.monotonic()

        @settings(
            # In rounds of at most 100 cycles, so the run stops close to n payloads.
            max_examples=max(1, min(100, n // (2 + bad_per_cycle))),
            deadline=None,
            database=None,
            phases=[Phase.generate],
            suppress_health_check=list(HealthCheck),
        )
        @given(st.data())
        def batch(data: st.DataObject) -> None:
            now = time.time_ns()
            phase = time.monotonic() - t0
            # The person walks from 4 m to 0.6 m of the robot and back every 4 s.
            walk = math.cos(2 * math.pi * phase / 4.0)
            sk = person(now, 2.3 + 1.7 * walk)
            arm = data.draw(st.floats(0.0, 2 * math.pi))
            js = seed(JointState, now, arm)
            mb = seed(MotionBound, now, arm)
            for key, msg in ((js_key, js), (mb_key, mb), (sk_key, sk)):
                b = CODEC.encode(msg)
                valid.add(b)
                h.send(key, Payload("valid", "", b, encoding_for(type(msg))), valid=True)
            # Bad payloads are made from templates (hypothesis needs the same message for
            # the same draws), then stamped now like the valid ones. A mutation that still
            # decodes and validates (a huge track id, a huge effort) is a valid input the
            # twin never sees, which the supervisor rightly uses: so the templates never
            # allow more than this cycle's valid inputs. The arm stands where the valid
            # joint state puts it (the same drawn pose), the person nearer than the valid
            # one ever is when bad payloads go out (0.6 m at the closest).
            templates = [
                (sk_key, person(T_TEMPLATE, 0.5)),
                (js_key, seed(JointState, T_TEMPLATE, arm)),
            ]
            # (No bad motion bounds here: one that still validates, a lower bound, is
            # a valid input that rightly allows more speed; access control keeps
            # robot/motion_bound to the robot. The kinds' fuzz covers its decoding.)
            # A bad payload that decodes (a huge joint angle) rightly stops the robot
            # and restarts its 0.5 s resume hold; at several a second it would never
            # move and the comparison would prove nothing. So none are sent for the
            # second of each walk the person is farthest (beyond 3.5 m), where the robot
            # must resume. (They are drawn all the same: hypothesis wants the same draws.)
            for _ in range(bad_per_cycle):
                key, msg = data.draw(st.sampled_from(templates))
                bad = data.draw(bad_payloads(msg))
                if walk < 0.7:
                    _send(h, key, bad, now)
            h.drain()
            # Valid inputs every ~10 ms, as the tracker and the controller send them.
            time.sleep(max(0.0, 0.008 - (time.time_ns() - now) / 1e9))

        while sum(h.sent.values()) < n:
            batch()

        # The odd keys, with valid inputs the twin sees too (the person far, the arm where
        # the seeds put it) and bad ones made from the nearer seeds.
        def valid_of(mt: type[Message], now: int) -> Message:
            return person(now, 3.0) if mt is Skeletons else seed(mt, now, 0.0)

        _feed_keys(h, 0, valid_of, valid.add)
        report = _check(h, targets)
    finally:
        h.stop()
    return report, _supervisor_twin_check(core.calls, valid)


def test_supervisor_overrides_never_exceed_what_the_valid_inputs_allow() -> None:
    report, (compared, moving, top) = _fuzz_supervisor(SUPERVISOR_FAST, 3)
    print(report.line())
    print(f"{compared} overrides compared with the twin, {moving} moving, max scale {top:.3f}")
    assert moving > 0, "the valid inputs never let the robot move: the comparison proves nothing"


# --- the long run ----------------------------------------------------------------------


@pytest.fixture
def soak_tmp(tmp_path: Path) -> Iterator[Path]:
    yield tmp_path


@pytest.mark.soak
@pytest.mark.timeout(3600)
@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # meshcat's, as above
@pytest.mark.filterwarnings("ignore::ResourceWarning")
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_soak_over_100000_payloads_to_every_subscriber(soak_tmp: Path) -> None:
    n = int(os.environ.get("HRICELL_FUZZ_PER_SERVICE", SOAK))
    lines = []
    total = 0
    for kind in SUBSCRIBERS:
        (soak_tmp / kind).mkdir()
        r = _fuzz(kind, n, soak_tmp / kind, DISTINCT_SOAK if n >= SOAK else DISTINCT_FAST)
        total += sum(r.sent.values())
        lines.append(r.line())
    r, (compared, moving, top) = _fuzz_supervisor(4 * n, 10)
    total += sum(r.sent.values())
    lines.append(r.line())
    lines.append(f"  supervisor: {compared} overrides vs the twin, {moving} moving, max {top:.3f}")
    print(
        "\nfuzzed payloads per service, structural kinds sent/decoded, and per subscription "
        "the odd keys (all survived, every rejection counted):"
    )
    print("\n".join(lines))
    print(f"total: {total} payloads")
    assert moving > 0
    assert total >= 100_000 or n < SOAK


# --- cases the fuzzer found, kept as plain tests ------------------------------------------


def test_supervisor_rejects_a_far_future_stamp_instead_of_latching_a_stop() -> None:
    """A skeleton stamped 2**64 ns was held by the core, which then ignored every older
    (valid) message: the robot stayed stopped for ever. Now it is rejected and counted."""
    h = _build("safety_supervisor", Path("."))
    node, bus = h.node, h.bus
    key = bus.key("human/skeletons")
    now = time.time_ns()
    node.on_message(bus.key("robot/joint_state"), seed(JointState, now))
    assert list(node.on_message(key, person(2**64, 1.5))) == []
    assert bus.rejects.counts() == {key: 1}
    assert "ahead of the clock" in (bus.rejects.last_reason(key) or "")
    [(_, out)] = node.on_message(key, person(now, 1.5))
    assert out.skeletons_stamp_ns == now  # the valid message is used, not shadowed


def test_calibration_stops_keeping_joint_states_once_it_has_failed(tmp_path: Path) -> None:
    """After a joint state without the robot's joints stopped the calibration, every later
    joint state was still queued and never drained: memory grew without bound."""
    h = _build("calibration", tmp_path)
    node, bus = h.node, h.bus
    wrong = msgspec.structs.replace(seed(JointState, 1), names=("a", "b", "c", "d", "e", "f"))
    node.on_message(bus.key("robot/joint_state"), wrong)
    assert "lacks the robot's joints" in node.failure
    for i in range(100):
        node._joints.append(seed(JointState, 2 + i))
    node.on_tick(0)
    assert not node._joints


def test_ar_overlay_counts_undecodable_camera_frames_in_the_heartbeat(tmp_path: Path) -> None:
    """Camera frames arrive raw; the ones that failed to decode were counted only in a
    private counter, not in the rejects the heartbeat carries. A frame tagged with another
    schema was decoded as an image all the same."""
    from bus import RawSample

    h = _build("ar_overlay", tmp_path)
    node, bus = h.node, h.bus
    key = bus.key("camera/c/depth")
    good = CODEC.encode(seed(Skeletons, 5))
    for i, (data, enc) in enumerate(
        [(b'{"stamp_ns": 1', "application/json"), (good, "application/json;hricell.Skeletons")]
    ):
        node.on_raw(RawSample(key, data, enc, received_ns=10**9 * (i + 1)))
    assert bus.rejects.counts() == {key: 2}
    assert bus.rejects.by_reason() == {key: {"truncated": 1, "wrong schema": 1}}


def test_ar_overlay_refuses_camera_frames_of_another_size(tmp_path: Path) -> None:
    """A depth frame 0 pixels wide (``"width": -0``, consistent with its step and data)
    decoded, and the real-part detector's arithmetic with the camera's rays raised
    ValueError (shapes (24,0) and (24,32)): the service died. Found by the soak."""
    from bus import RawSample
    from bus.messages import RawImage

    h = _build("ar_overlay", tmp_path)
    node, bus = h.node, h.bus
    frame = seed(RawImage, T_TEMPLATE)
    assert isinstance(frame, RawImage) and frame.encoding == "16UC1"
    thin = msgspec.structs.replace(frame, width=0)
    key = bus.key("camera/c/depth")
    assert (
        list(node.on_raw(RawSample(key, CODEC.encode(thin), encoding_for(RawImage), 10**9))) == []
    )
    assert bus.rejects.counts() == {key: 1}
    assert "image 0x24 16UC1, expected 32x24 16UC1" in (bus.rejects.last_reason(key) or "")
    [(_, parts)] = node.on_raw(
        RawSample(key, CODEC.encode(frame), encoding_for(RawImage), 2 * 10**9)
    )
    assert parts.camera == "c"


def test_sim_counts_refused_driver_commands_in_the_heartbeat(tmp_path: Path) -> None:
    from bus.messages import DriverCommand

    h = _build("sim", tmp_path)
    node, bus = h.node, h.bus
    node.commands.put(DriverCommand(stamp_ns=1, action="move", goal_rad=(0.1, 0.2)))
    node._apply_commands()
    key = bus.key("robot/driver/command")
    assert node.bad_commands == 1 and bus.rejects.counts() == {key: 1}
    assert "goal_rad has 2 values" in (bus.rejects.last_reason(key) or "")


def test_integers_of_a_thousand_digits_are_refused_at_decode() -> None:
    """A joint state stamped with a 1,000-digit integer decoded (msgspec hands integers
    of up to 4,300 digits to Python's int), and the supervisor's clock check raised
    OverflowError making a float of it: the service died. Integers past int64 are now
    refused at decode, in every schema."""
    valid = CODEC.encode(seed(JointState, T_TEMPLATE))
    huge = valid.replace(str(T_TEMPLATE).encode(), b"9" * 1000)
    with pytest.raises(msgspec.ValidationError, match=r"Expected `int` <= 9223372036854775807"):
        CODEC.decode(huge, JointState)
    assert CODEC.decode(
        valid.replace(str(T_TEMPLATE).encode(), str(2**63 - 1).encode()), JointState
    )
    people = CODEC.encode(person(T_TEMPLATE, 1.0)).replace(
        b'"track_id":1', b'"track_id":' + b"9" * 1000
    )
    with pytest.raises(msgspec.ValidationError, match=r"<= 9223372036854775807 - at `\$.people"):
        CODEC.decode(people, Skeletons)


def test_event_handler_takes_no_sender_from_a_key_outside_commands(tmp_path: Path) -> None:
    """A put on hricell/<cell>/*/abcdefgprogram reaches commands/* (zenoh delivers it
    under that key); the sender was taken from the key's characters after the length of
    'hricell/<cell>/commands/', 'program', and its stop was obeyed and answered."""
    from bus import RawSample
    from bus.messages import RobotCommand

    h = _build("event_handler", tmp_path)
    node, bus = h.node, h.bus
    cmd = RobotCommand(stamp_ns=time.time_ns(), request_id="r1", sender="program", kind="stop")
    for key in ("hricell/fz/*/abcdefgprogram", "hricell/*/commands/xprogram", "hricell/fz/**"):
        out = list(node.on_raw(RawSample(key, CODEC.encode(cmd), encoding_for(RobotCommand), 1)))
        assert out == [], (key, out)
        assert "must be lower-case letters" in (bus.rejects.last_reason(key) or ""), key
    assert sum(bus.rejects.counts().values()) == 3
    [(reply_key, reply)] = node.on_raw(
        RawSample(bus.key("commands/program"), CODEC.encode(cmd), encoding_for(RobotCommand), 1)
    )
    assert reply_key == bus.key("commands/program/result") and reply.status == "done"


def test_recorder_survives_more_keys_than_a_recording_has_channels(tmp_path: Path) -> None:
    """MCAP numbers channels with 16 bits: the 65,536th distinct key raised struct.error
    in the writer and the recorder of hricell/<cell>/** died. Keys past the recording's
    channel limit are refused and counted; the recording goes on and closes readable."""
    from bus import RawSample
    from bus.mcap_reader import RecordingReader
    from bus.mcap_writer import MAX_CHANNELS

    h = _build("recorder", tmp_path)
    node, bus = h.node, h.bus
    n = 2**16 + 10
    for i in range(n):
        node.on_raw(RawSample(f"hricell/fz/commands/k{i}", b"{}", "application/json", i + 1))
    assert bus.rejects.total() == n - MAX_CHANNELS
    assert "channels already" in (bus.rejects.last_reason(OTHER_KEYS) or "")  # past MAX_KEYS
    ok = CODEC.encode(seed(JointState, T_TEMPLATE))
    node.on_raw(RawSample(bus.key("commands/k0"), ok, "application/json", n + 1))  # known
    node.close()
    assert sum(1 for _ in RecordingReader(node.out_path).messages()) == MAX_CHANNELS + 1


def test_reject_reasons_are_classed() -> None:
    import logging

    from bus import RejectCounter

    c = RejectCounter(logging.getLogger("t"))
    for reason in (
        "hricell.JointState: Input data was truncated",
        "hricell.JointState: Object missing required field `stamp_ns`",
        "hricell.JointState: Invalid enum value 2 - at `$.schema_version`",
        "hricell.JointState: Expected `int` >= 0 - at `$.stamp_ns`",
        "hricell.JointState: Expected `array`, got `str` - at `$.position_rad`",
        "hricell.JointState: position_rad has 2 entries, expected 1 (one per name)",
        "hricell.JointState: Number out of range - at `$.position_rad[0]`",
        "schema 'hricell.Heartbeat', expected 'hricell.JointState'",
        "hricell.JointState: JSON is malformed: invalid character (byte 0)",
        "refused: goal_rad has 2 values, the robot has 6 joints",
        "",
    ):
        c.reject("k", reason)
    assert c.by_reason() == {
        "k": {
            "truncated": 1,
            "missing field": 1,
            "wrong version": 1,
            "out of range": 1,
            "wrong type": 1,
            "wrong length": 1,
            "not finite": 1,
            "wrong schema": 1,
            "malformed JSON": 1,
            "invalid value": 2,
        }
    }
    assert c.last_reason("k") == "no reason given"


def _viewer_node(bus: FuzzBus) -> Any:
    """A viewer node on ``bus`` without its meshcat server: only on_message is tested."""
    from services.viewer.core import ViewerCore, ViewerSettings
    from services.viewer.node import ViewerNode

    node = ViewerNode.__new__(ViewerNode)
    node.bus = bus
    node.core = ViewerCore(
        load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml"), ViewerSettings()
    )
    return node


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # meshcat's zmq import
def test_viewer_refuses_parts_whose_colour_meshcat_cannot_send() -> None:
    """An ``ar/parts`` colour of 2**64 decoded (the schema does not bound it) and made
    every later frame of the viewer raise in meshcat's encoder: the service died."""
    bus = FuzzBus("fz")
    node = _viewer_node(bus)
    parts = seed(ArParts, 1)
    assert isinstance(parts, ArParts)
    bad = msgspec.structs.replace(parts.parts[0], colour_rgb=(2**64, 0, 0))
    key = bus.key("ar/parts")
    node.on_message(key, msgspec.structs.replace(parts, parts=(bad,)))
    assert bus.rejects.counts() == {key: 1} and node.core._virtual is None
    node.on_message(key, parts)
    assert node.core._virtual == parts


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # meshcat's zmq import
def test_viewer_refuses_people_and_parts_too_far_to_draw() -> None:
    """A skeleton joint at 1e200 m (finite) overflowed the viewer's drawing arithmetic
    on every frame after it: found by the fuzz on a fresh clone. The decoder refuses
    such a joint now; the viewer still refuses one that bypassed it."""
    from bus.messages.base import MAX_CELL_COORD_M

    bus = FuzzBus("fz")
    node = _viewer_node(bus)
    sk = person(T_TEMPLATE, 0.0)
    assert isinstance(sk, Skeletons)
    j = sk.people[0].joints[0]
    with pytest.raises(ValueError, match=r"position_m\[0\] = 1e\+200 is beyond 10000 m"):
        msgspec.structs.replace(j, position_m=(1e200, 0.0, 0.0))
    far_joint = msgspec.structs.replace(j)
    msgspec.structs.force_setattr(far_joint, "position_m", (1e200, 0.0, 0.0))
    far = msgspec.structs.replace(
        sk,
        people=(
            msgspec.structs.replace(sk.people[0], joints=(far_joint, *sk.people[0].joints[1:])),
        ),
    )
    key = bus.key("human/skeletons")
    node.on_message(key, far)
    assert bus.rejects.counts() == {key: 1}
    assert MAX_CELL_COORD_M < 1e200
    node.on_message(key, sk)
    node.core.frame(T_TEMPLATE)  # draws without overflow
    # A virtual part far away (the AR overlay builds held parts from hands, so they are
    # not refused at decode): refused here, counted.
    parts = seed(ArParts, 1)
    assert isinstance(parts, ArParts)
    far_part = msgspec.structs.replace(parts.parts[0], position_m=(0.0, 2e200, 0.0))
    pkey = bus.key("ar/parts")
    node.on_message(pkey, msgspec.structs.replace(parts, parts=(far_part,)))
    assert bus.rejects.counts()[pkey] == 1 and node.core._virtual is None
