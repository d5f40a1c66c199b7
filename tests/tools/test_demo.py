"""A shortened demo (the main job) through the real launcher, as on a fresh machine:
a numba cache holding only what the warm-up compiles into an empty one, every service
its own process, the report's facts checked against its own recording, and no kernel
compiled once the services run."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from bus import Codec, RawSample
from bus.mcap_reader import RecordingReader
from bus.mcap_writer import McapRecorder
from bus.messages import ArEvent, Heartbeat, Skeletons, SpeedOverride

from ..conftest import REPO_ROOT, SHARED_DATA
from .kernels import cache_index, service_kernels

# A whole cell judged on its story or timing: not beside other tests (make test).
pytestmark = pytest.mark.alone

DURATION_S = 45


@pytest.fixture(scope="module")
def demo_run(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[subprocess.CompletedProcess[str], Path]:
    """One short demo for the module's tests: its process and output folder."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"{SHARED_DATA} is absent (the demo's configs point into it)")
    out = tmp_path_factory.mktemp("demo") / "demo"
    cache = out.parent / "numba"
    # As a new user's first run: nothing the earlier tests compiled is there. `make
    # test` warms its own cache once from empty (HRICELL_TEST_WARM_CACHE, written by the
    # warm-up alone), so the demo starts on a copy of it; run alone, the demo's own
    # warm-up compiles everything from an empty folder.
    warm = os.environ.get("HRICELL_TEST_WARM_CACHE")
    if warm and Path(warm).is_dir():
        shutil.copytree(warm, cache)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.cli",
            "demo",
            "--duration",
            str(DURATION_S),
            "--out",
            str(out),
        ],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=700,
        env=env,
    )
    return proc, out


@pytest.mark.timeout(720)  # with the module's demo, compiled from an empty cache
def test_a_short_demo_runs_the_whole_cell_and_reports_from_its_recording(demo_run) -> None:
    proc, out = demo_run
    cache = out.parent / "numba"
    report = json.loads((out / "report.json").read_text())
    if proc.returncode != 0:
        # Whole, not as an assertion's shortened repr: a failure on another machine
        # must say which link of the chain was late (the violation episodes) and what
        # the health monitor did.
        said = [
            line
            for line in proc.stdout.splitlines()
            if line.startswith(("demo failed", "safety:", "  violation"))
        ]
        pytest.fail(
            "\n".join(
                [
                    *said,
                    "safety: " + json.dumps(report["safety"], indent=1),
                    "services: " + json.dumps(report.get("services"), indent=1),
                    "assembly: " + json.dumps(report["assembly"]),
                    "stderr (end): " + proc.stderr[-3000:],
                ]
            ),
            pytrace=False,
        )
    # The low-confidence joints' error near the robot is measured (docs/safety.md).
    low = report["tracking"]["low_confidence_near_robot_m"]
    assert low is None or (low["n"] > 0 and low["max_m"] >= low["p99_m"] >= low["p50_m"])
    # Every service of the cell was its own process and healthy at the end.
    services = report["services"]
    expected = {"sim", "skeleton", "arm_tracker", "safety", "robot", "events", "assembly", "ar"}
    assert expected <= set(services), services
    assert all(s["healthy"] for s in services.values()), services
    assert report["safety"]["violations"] == 0
    # The figures come from the recording: count its events again here.
    counts: Counter[str] = Counter()
    placed = 0
    compiled: dict[str, int] = {}
    codec = Codec()
    for m in RecordingReader(out / "recording.mcap").messages():
        stream = m.key.split("/", 2)[2]
        counts[stream] += 1
        if m.key.endswith("ar/events") and codec.decode(m.data, ArEvent).kind == "placed":
            placed += 1
        if stream.startswith("health/"):
            hb = codec.decode(m.data, Heartbeat)
            compiled[hb.service] = max(compiled.get(hb.service, 0), hb.kernels_compiled)
    assert report["assembly"]["virtual_parts_placed"] == placed >= 1
    assert report["assembly"]["real_parts_placed"] >= 1
    # the cycle time with the person, and the same moves alone (both printed)
    cycle = report["assembly"]["cycle_time"]
    assert cycle["moves"] >= 6 and cycle["with_person_s"] > 0 and cycle["alone_s"] > 0, cycle
    assert "assembly cycle:" in proc.stdout
    # The warm-up compiled every kernel the services call: none was compiled while they
    # ran (each process counts numba's cache misses in its heartbeat) ...
    assert expected <= set(compiled), compiled
    assert not {n: c for n, c in compiled.items() if c}, compiled
    # ... and every cached kernel a service can reach is in the cache the warm-up filled,
    # so a kernel added without its warm-up fails here even if this run never called it.
    missing = {k: f for k, f in service_kernels().items() if k not in cache_index(cache)}
    assert not missing, f"kernels the warm-up does not compile: {missing}"
    for stream in (
        "human/skeletons", "tracking/arm", "safety/speed_override", "robot/status",
        "ar/real_parts", "camera/front/overlay_jpeg", "sim/truth/skeletons",
        "robot/motion_bound",
    ):  # fmt: skip
        assert counts[stream] > 0, stream
    # The person came close: the robot slowed or stopped for them; the robot worked.
    assert report["safety"]["slowdowns"] + report["safety"]["stops"] >= 1, report["safety"]
    assert report["tracking"]["skeleton_frames"] > 0 and report["tracking"]["arm_estimates"] > 0
    assert (out / "report.html").read_text().count("data:image/png;base64") == 2  # 2 plots
    assert (out / "demo.png").stat().st_size > 10_000


def test_the_cells_latency_and_each_services_cost_come_from_the_recording(demo_run) -> None:
    _, out = demo_run
    report = json.loads((out / "report.json").read_text())
    codec = Codec()
    frames: list[int] = []
    overrides: list[tuple[int, int | None]] = []
    beats: dict[str, list[Heartbeat]] = {}
    for m in RecordingReader(out / "recording.mcap").messages():
        if m.key.endswith("/human/skeletons"):
            frames.append(codec.decode(m.data, Skeletons).stamp_ns)
        elif m.key.endswith("/safety/speed_override"):
            overrides.append(
                (m.log_time_ns, codec.decode(m.data, SpeedOverride).skeletons_stamp_ns)
            )
        elif "/health/" in m.key:
            hb = codec.decode(m.data, Heartbeat)
            if hb.status != "stopping":
                beats.setdefault(hb.service, []).append(hb)
    # Each depth frame (its skeletons' stamp) to the first override that reached it.
    got = []
    pending, i, reached = sorted(frames), 0, -1
    for recv, used in overrides:
        reached = max(reached, used or -1)
        while i < len(pending) and pending[i] <= reached:
            got.append((recv - pending[i]) / 1e6)
            i += 1
    lat = report["latency_ms"]["depth frame -> override, front (sensor stamp -> recorder)"]
    assert lat["n"] == len(got) > 0
    assert lat["max"] == round(max(got), 2)
    assert lat["p50"] <= lat["p95"] <= lat["p99"] <= lat["max"]
    published = report["latency_ms"]["depth frame -> override, front (published -> recorder)"]
    assert 0 < published["n"] <= lat["n"] and published["p50"] < lat["p50"]
    # Every service's cost, from its own heartbeats.
    cost = report["services_cost"]
    for name in ("sim", "skeleton", "arm_tracker", "safety", "robot", "ar", "recorder"):
        hb = beats[name]
        assert cost[name]["heartbeats"] == len(hb), name
        assert cost[name]["rss_peak_mb"] == round(max(b.rss_bytes for b in hb) / 1e6, 1)
        # The proportional set was read (Linux), and the report gives the last reading.
        pss = [b.pss_bytes for b in hb if b.pss_bytes and b.pid == hb[-1].pid]
        assert pss and cost[name]["pss_last_mb"] == round(pss[-1] / 1e6, 1), name
        if len({b.pid for b in hb}) == 1:
            share = (hb[-1].cpu_s - hb[0].cpu_s) / (hb[-1].uptime_s - hb[0].uptime_s)
            assert cost[name]["cpu_s_per_s"] == pytest.approx(share, abs=6e-4), name
    assert "<table>" in (out / "report.html").read_text()  # the cost table


def test_the_demo_recording_holds_its_3d_scene(demo_run) -> None:
    """The recorder writes the scene (configs/demo.toml's ``[services.recorder.scene]``):
    every Foxglove message decodes with Foxglove's classes, every frame reaches ``base``,
    the people are their skeletons (tests/scene/scene_checks.py), and the scene is at
    most 30 % of the rest; ``hricell scene`` makes it again from the recording alone."""
    pytest.importorskip("foxglove_schemas_protobuf")
    from ..scene.scene_checks import check_scene

    _proc, out = demo_run
    src = out / "recording.mcap"
    count = check_scene(src)
    assert count["foxglove.FrameTransforms"] > 0 and count["foxglove.SceneUpdate"] > 0
    clouds = Counter(
        m.key.split("/")[-2] for m in RecordingReader(src).messages() if m.key.endswith("/points")
    )
    assert set(clouds) == {"front", "table"} and min(clouds.values()) >= DURATION_S // 2, clouds
    # the same recording without its scene and the cameras' point clouds, written as
    # the recorder writes (zstd chunks closed every 0.5 s of log time)
    bare = McapRecorder(out.parent / "bare.mcap")
    for m in RecordingReader(src).messages():
        if "/scene/" not in m.key and not m.key.endswith("/points"):
            bare.write(RawSample(m.key, m.data, m.encoding, m.log_time_ns))
            bare.maybe_flush(m.log_time_ns)
    bare.close()
    growth = src.stat().st_size / (out.parent / "bare.mcap").stat().st_size - 1
    print(
        f"scene: {dict(count)}, point clouds {dict(clouds)}; the recording is "
        f"{100 * growth:.1f} % larger with them"
    )
    assert growth <= 0.3
    dst = out.parent / "scene.mcap"
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "scene", str(src), "--out", str(dst)],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    # the layout beside it names channels the recording has
    import json

    layout = (out / "foxglove_layout.json").read_text()
    # ... and the picture of the scene, from the scene channels alone
    assert (out / "scene.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    channels = {m.key for m in RecordingReader(src).messages()}
    for topic in json.loads(layout)["content"]["items"][0]["content"]["config"]["topics"]:
        assert topic in channels, topic
    again = check_scene(dst)  # the same scene, made again from the recording alone
    # The scene is made in the order messages arrive; the recorder's arrival order and
    # the recording's time order may differ for messages a few ms apart (an envelope
    # redrawn or not; the cameras' transforms go out by whichever stream's stamp passes
    # the second first).
    for schema in ("foxglove.SceneUpdate", "foxglove.FrameTransforms"):
        assert abs(again[schema] - count[schema]) <= max(2, count[schema] // 500), schema
