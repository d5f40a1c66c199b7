"""The demo report's cell latency (depth frame -> override per camera) and per-service
cost (from heartbeats), on messages made here; the same code reads the demo's recording
in tests/tools/test_demo.py."""

from __future__ import annotations

import tomllib
from types import SimpleNamespace

import pytest

from bus.messages import Heartbeat, JointState, Person, SkeletonJoint, Skeletons, SpeedOverride
from configs import CONFIGS_DIR
from tools.demo.cost import COST_COLUMNS, ServiceCost, cost_rows, cost_total_row
from tools.demo.latency import FrameLatency, summary_ms, tracker_cameras
from tools.demo.report import _low_confidence_errors, _note_violation, _spread

MS = 1_000_000


def test_each_frame_is_timed_to_the_first_override_that_used_it() -> None:
    lat = FrameLatency({"skeleton": "front"})
    # Frames stamped 0 and 100 ms, published 20 ms later; their skeletons reach the
    # recorder at 30 and 130 ms.
    for stamp in (0, 100 * MS):
        lat.on_camera_info("front", stamp, stamp + 20 * MS)
        lat.on_skeletons("skeleton", stamp, stamp + 30 * MS)
    lat.on_override(None, 10 * MS)  # no skeletons yet: answers no frame
    lat.on_override(0, 35 * MS)  # the first on frame 0
    lat.on_override(0, 45 * MS)  # a tick on the same frame: not its latency
    lat.on_override(100 * MS, 140 * MS)
    lat.on_override(None, 150 * MS)  # a fail-safe does not undo what was reached
    got = lat.per_camera_ms()["front"]
    assert got["sensor"] == [35.0, 40.0]
    assert got["published"] == [15.0, 20.0]
    assert got["unanswered"] == 0 and got["tracked"] == 2 and got["frames"] == 2
    # A window by stamp; a frame after the last override is unanswered.
    lat.on_camera_info("front", 200 * MS, 220 * MS)
    lat.on_skeletons("skeleton", 200 * MS, 230 * MS)
    late = lat.per_camera_ms(since_ns=50 * MS)["front"]
    assert late["sensor"] == [40.0] and late["unanswered"] == 1 and late["frames"] == 2
    names = set(lat.report_entries())
    assert names == {
        "depth frame -> override, front (sensor stamp -> recorder)",
        "depth frame -> override, front (published -> recorder)",
    }


def test_a_frame_a_tracker_skipped_is_answered_by_the_override_on_a_newer_one() -> None:
    lat = FrameLatency()  # no config: the camera is named by its tracker
    lat.on_skeletons("tracker_a", 0, 30 * MS)
    lat.on_skeletons("tracker_a", 66 * MS, 90 * MS)
    lat.on_override(66 * MS, 95 * MS)
    assert lat.per_camera_ms()["tracker_a"]["sensor"] == [95.0, 29.0]
    assert lat.per_camera_ms()["tracker_a"]["published"] == []  # no camera_info


def test_summary_has_the_documented_quantiles() -> None:
    s = summary_ms([float(x) for x in range(1, 101)])
    assert s == {"p50": 50.5, "p95": 95.05, "p99": 99.01, "max": 100.0, "n": 100}


def test_the_demo_configs_tracker_watches_the_front_camera() -> None:
    raw = tomllib.loads((CONFIGS_DIR / "demo.toml").read_text())["services"]
    assert tracker_cameras(raw) == {"skeleton": "front"}
    two = {
        "a": {"kind": "skeleton", "camera": {"name": "cam0"}},
        "skeleton_b": {"kind": "skeleton", "camera": {"name": "cam1"}},
        "skeleton": {"kind": "sim", "camera": {"name": "x"}},
    }
    assert tracker_cameras(two) == {"a": "cam0", "skeleton_b": "cam1"}


def _beat(
    service: str, pid: int, uptime_s: float, cpu_s: float, rss_mb: float, **kw: object
) -> Heartbeat:
    return Heartbeat(
        stamp_ns=int(1e18 + uptime_s * 1e9),
        service=service,
        kind="skeleton",
        host="cellpc",
        pid=pid,
        seq=int(uptime_s * 2),
        uptime_s=uptime_s,
        period_s=0.5,
        cpu_s=cpu_s,
        rss_bytes=int(rss_mb * 1e6),
        **kw,  # type: ignore[arg-type]
    )


def test_cpu_share_is_from_the_first_heartbeat_on_and_summed_over_restarts() -> None:
    cost = ServiceCost()
    # 3 s of CPU importing before the first beat; then 0.5 s/s for 60 s.
    for k in range(121):
        pss = int(150e6) if k % 20 == 0 else 0  # not read at every beat
        cost.on_heartbeat(
            _beat("skeleton", 10, k * 0.5, 3.0 + 0.25 * k, 300 + k % 7, pss_bytes=pss)
        )
    stopping = _beat("skeleton", 10, 61.0, 40.0, 200, status="stopping", pss_bytes=int(9e8))
    cost.on_heartbeat(stopping)  # ignored
    # Another service restarted: 0.2 s/s for 10 s, then a new process at 0.4 s/s for 10 s.
    for k in range(21):
        cost.on_heartbeat(_beat("ar", 20, k * 0.5, 1.0 + 0.1 * k, 400, pss_bytes=int(3e8)))
    for k in range(21):
        cost.on_heartbeat(_beat("ar", 21, k * 0.5, 2.0 + 0.2 * k, 500, pss_bytes=int(2.5e8)))
    got = cost.report(last_s=5.0)
    sk = got["skeleton"]
    assert sk["cpu_s_per_s"] == pytest.approx(0.5) and sk["cpu_s_per_s_last"] == pytest.approx(0.5)
    assert sk["rss_peak_mb"] == 306.0 and sk["rss_last_mb"] == 300 + 120 % 7
    assert sk["heartbeats"] == 121 and sk["span_s"] == 60.0 and sk["processes"] == 1
    ar = got["ar"]
    assert ar["cpu_s_per_s"] == pytest.approx(0.3) and ar["cpu_s_per_s_last"] == pytest.approx(0.4)
    assert ar["processes"] == 2 and ar["rss_peak_mb"] == 500.0
    # The proportional set: the last process's last reading (read every few beats).
    assert sk["pss_last_mb"] == 150.0 and ar["pss_last_mb"] == 250.0
    rows = cost_rows(got)
    want = ("skeleton", "0.500", "0.500", "306.0", f"{300 + 120 % 7:.1f}", "150.0")
    assert rows[0] == want
    assert [r[0] for r in rows] == ["skeleton", "ar"] and len(COST_COLUMNS) == len(rows[0])
    total = cost_total_row(got)
    assert total[0] == "all" and len(total) == len(COST_COLUMNS)
    assert total[1] == "0.800" and total[3] == "806.0" and total[5] == "400.0"


def test_a_lone_heartbeat_without_memory_gives_no_figures() -> None:
    cost = ServiceCost()
    cost.on_heartbeat(_beat("router_cellpc", 5, 0.0, 0.0, 0.0))
    got = cost.report()["router_cellpc"]
    assert got["cpu_s_per_s"] is None and got["rss_peak_mb"] is None
    assert cost_rows({"router_cellpc": got}) == [("router_cellpc", "-", "-", "-", "-", "-")]
    # A sum over services where one figure is unknown is unknown, not a smaller sum.
    assert cost_total_row({"router_cellpc": got, "x": {"cpu_s_per_s": 0.5}})[1] == "-"


def test_violating_joint_states_half_a_second_apart_are_one_episode_with_its_ages() -> None:
    override = SpeedOverride(stamp_ns=0, frame_id="base", scale=0.5, stop=False, seq=1, reason="r")
    truth = Skeletons(stamp_ns=10 * MS, frame_id="base", source="sim", people=())

    def joints(stamp_ns: int) -> JointState:
        return JointState(stamp_ns=stamp_ns, frame_id="base", names=("j1",), position_rad=(0.0,))

    episodes: list[dict] = []
    for t, stamp, sep in ((1.0, 40 * MS, 0.3), (1.2, 240 * MS, 0.2), (2.0, 1040 * MS, 0.4)):
        _note_violation(
            episodes, t, joints(stamp), override, truth, SimpleNamespace(limiting_separation_m=sep)
        )
    assert len(episodes) == 2
    first = episodes[0]
    assert (first["start_s"], first["end_s"], first["samples"]) == (1.0, 1.2, 2)
    assert first["min_separation_m"] == 0.2 and first["override_scale"] == 0.5
    assert first["max_override_age_s"] == 0.24 and first["max_truth_age_s"] == 0.23
    assert episodes[1]["samples"] == 1 and episodes[1]["max_override_age_s"] == 1.04


def test_low_confidence_errors_are_of_people_near_the_robot_matched_by_spine_base() -> None:
    from bus.messages import Person, SkeletonJoint

    def person(track: int, x: float, hand_dx: float, hand_conf: float) -> Person:
        def joint(name: str, pos: tuple[float, float, float], conf: float) -> SkeletonJoint:
            return SkeletonJoint(name=name, position_m=pos, confidence=conf)  # type: ignore[arg-type]

        return Person(
            track_id=track,
            joints=(
                joint("spine_base", (x, 0.0, 1.0), 1.0),
                joint("hand_left", (x + hand_dx, 0.3, 1.2), hand_conf),
            ),
        )

    truth = Skeletons(
        stamp_ns=1,
        frame_id="base",
        source="sim",
        people=(person(1, 1.0, 0.0, 1.0), person(2, 3.0, 0.0, 1.0)),
    )
    tracked = Skeletons(
        stamp_ns=1, frame_id="base", source="t",
        people=(person(7, 1.0, 0.2, 0.1), person(8, 3.0, 0.5, 0.1), person(9, 1.0, 0.3, 0.9)),
    )  # fmt: skip
    # the far person (3 m) and the confident hand are left out; the near one's is 0.2 m off
    errors = _low_confidence_errors(tracked, truth, below=0.5, near_m=1.5)
    assert errors == pytest.approx([0.2])
    assert _spread(errors) == {"n": 1, "p50_m": 0.2, "p99_m": 0.2, "max_m": 0.2}
    assert _spread([]) is None
