"""``pipeline.demo_cell_*``: the demo's whole cell, every service its own process, timed
as the demo's report times it.

The cell is the one ``hricell demo`` runs: :func:`tools.demo.config.demo_config`
writes ``configs/demo.toml`` for a run (outputs into a temporary folder) and ``hricell
launch`` starts it, compiled kernels warmed up first; only its router listens on a free
port (a demo run on this host at the same time listens on the config's). The bench
joins the bus to read heartbeats, and once every service has sent one and every
skeleton tracker and the supervisor say ``ok`` it measures for a fixed time, stops the
cell, and reads the cell's own recording with the report's
:class:`~tools.demo.latency.FrameLatency`: per tracker camera, a depth frame's
publication (its ``camera_info``, sent right after it, received by the recorder) -> the
first speed override received by the recorder that used that frame. The simulator's
rendering and its modelled camera latency (the sensor stamp is the exposure) come
before the publication, so they are outside the timed span; the simulator's CPU use is
not (it shares the cores, as in the demo). The span from the sensor stamp is in the
note.

Not run with ``--quick``: the cell's ten processes take longer to be up on a 2-core
host than the whole smoke run (docs/bench.md; ``make bench`` runs it).

Baseline, in the same run before any cell starts: the demo scenario's frames of each
tracker camera (its first visit: the person walking in, their gestures, standing at the
table), rendered by the simulator core beforehand, through the same cores (decode,
tracker, skeleton message, then the supervisor with the demo's safety config) in this
process at that camera's rate, idle between frames as the services are: what the
latency would be if nothing but the work itself took time.
"""

from __future__ import annotations

import sys
import tempfile
import threading
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from bus import Codec
from bus.mcap_reader import RecordingReader
from bus.messages import CameraInfo, Heartbeat, RawImage, Skeletons, SpeedOverride
from configs import CONFIGS_DIR
from services.cellconfig import CellConfig, load_cell_config
from sim.engine import CellSim
from sim.run import run
from sim.scene import SimSettings
from tools.bench.framework import BenchReport, Metric, percentile
from tools.bench.pipeline_baseline import in_process
from tools.bench.pipeline_cell import PipelineCell, connect, tracker_name
from tools.bench.pipeline_frames import CAMERAS, FrameSet
from tools.demo.config import demo_config, to_toml
from tools.demo.cost import ServiceCost
from tools.demo.latency import FrameLatency, tracker_cameras

__all__ = [
    "DEMO_PLAN",
    "DemoCellResult",
    "DemoPlan",
    "cell_differences",
    "demo_baseline",
    "differences_text",
    "measure_demo_cell",
    "render_demo_frames",
    "report_demo_cell",
]

CONFIGS = CONFIGS_DIR
DEMO = CONFIGS / "demo.toml"


@dataclass(frozen=True)
class DemoPlan:
    """How long the demo cell's phases run.

    Attributes:
        measure_s: Measured seconds of the running cell.
        ready_limit_s: Longest wait for the cell to be up (services importing, the
            trackers learning the background).
        frames_from_s: Cell time of the first frame of the baseline's scenario span.
        frames_s: Length of that span.
    """

    measure_s: float
    ready_limit_s: float
    frames_from_s: float
    frames_s: float


#: 40 s of the running cell; the baseline's frames are the person's first visit
#: (walking in from 8 s, the gestures, standing at the table) from 8 to 20 s.
DEMO_PLAN = DemoPlan(measure_s=40.0, ready_limit_s=240.0, frames_from_s=8.0, frames_s=12.0)


@dataclass
class DemoCellResult:
    """What the demo cell measured.

    Attributes:
        published_ms: Per tracker camera: frame published -> its first override, ms.
        sensor_ms: Per tracker camera: frame's sensor stamp -> its first override, ms.
        frames: Per tracker camera: frames published in the window.
        tracked: Per tracker camera: frames its tracker published skeletons for.
        unanswered: Per tracker camera: tracked frames no recorded override reached.
        cost: Per service: its ``services_cost`` entry over the window.
        window_s: The measured window.
        waited_s: From the launch to the cell being up.
    """

    published_ms: dict[str, list[float]] = field(default_factory=dict)
    sensor_ms: dict[str, list[float]] = field(default_factory=dict)
    frames: dict[str, int] = field(default_factory=dict)
    tracked: dict[str, int] = field(default_factory=dict)
    unanswered: dict[str, int] = field(default_factory=dict)
    cost: dict[str, dict[str, Any]] = field(default_factory=dict)
    window_s: float = 0.0
    waited_s: float = 0.0


def _say(text: str) -> None:
    print(f"bench pipeline: {text}", file=sys.stderr, flush=True)


def _write_config(folder: Path, endpoint: str | None) -> Path:
    """The demo's run config in ``folder``, its router on ``endpoint`` if given."""
    path = demo_config(DEMO, folder, viewer=False)
    if endpoint is not None:
        doc = tomllib.loads(path.read_text())
        for host in doc["hosts"]:
            if "router" in host:
                host["router"]["listen"] = [endpoint]
        path.write_text(f"# hricell bench pipeline: {DEMO}, its router moved\n" + to_toml(doc))
    return path


def _demo_services() -> tuple[CellConfig, dict[str, Any]]:
    with tempfile.TemporaryDirectory() as tmp:
        path = _write_config(Path(tmp), None)
        return load_cell_config(path), tomllib.loads(path.read_text())["services"]


def _sim_settings(cell: CellConfig) -> SimSettings:
    settings = cell.service("sim").settings
    assert isinstance(settings, SimSettings)
    return settings


def cell_differences() -> list[str]:
    """How the pipeline benchmark's own cell differs from the demo's, from both configs."""
    cell, raw = _demo_services()
    sim = _sim_settings(cell)
    trackers = tracker_cameras(raw)
    host = cell.hosts[0]
    cams = ", ".join(
        f"{c.name} {c.fps:g} fps"
        + (
            " depth only"
            if not c.render_rgb
            else " depth and colour"
            if c.rgb_every == 1
            else f" depth, colour every {c.rgb_every} frames"
        )
        + f", published {c.timing.latency_s * 1e3:g} +- {c.timing.jitter_s * 1e3:g} ms "
        "after exposure"
        for c in sim.cameras
    )
    people = "; ".join(
        f"{p.start_xy_m} -> {p.end_xy_m} m at {p.speed_m_s:g} m/s from {p.start_s:g} s"
        for p in sim.people
    )
    safety = _safety_config(cell).name
    bench_cams = ", ".join(f"{c.name} {c.fps:g} fps (depth only)" for c in CAMERAS)
    return [
        f"cameras: bench {bench_cams}, played by the bench (stamped when published) | "
        f"demo {cams}, rendered live by the simulator",
        f"skeleton trackers: bench one per camera "
        f"({', '.join(tracker_name(c.name) for c in CAMERAS)}) | demo "
        + ", ".join(f"{t} on {c}" for t, c in trackers.items())
        + " (the other cameras feed the arm tracker and the AR overlay)",
        f"services: bench {', '.join(tracker_name(c.name) for c in CAMERAS)}, safety "
        f"(and the router) | demo {', '.join(host.services)} (and the router)",
        f"people: bench 1, 2 or 4 walking to and fro 1.6-3 m in front of the robot | demo "
        f"{len(sim.people)}: {people}, with {len(sim.gestures)} scripted gestures",
        "robot: bench at home, joint states from the bench at 125 Hz | demo moving (the "
        f"assembly program), joint states from the simulator at {sim.joint_state_rate_hz:g} Hz",
        f"safety config: bench safety.toml | demo {safety}",
        "timed: bench frame published by the bench -> override received by the bench | "
        "demo_cell rows: frame published by the simulator (its camera_info at the recorder) "
        "-> override received by the recorder; the simulator's rendering and camera latency "
        "are outside the span, its CPU use is not",
    ]


def _kind(cell: CellConfig, name: str) -> str:
    try:
        return cell.service(name).kind
    except (KeyError, ValueError):
        return ""


def _safety_config(cell: CellConfig) -> Path:
    """The safety config file of the cell's supervisor."""
    name = next(s for s in cell.hosts[0].services if _kind(cell, s) == "safety_supervisor")
    return Path(cell.service(name).settings.config)


def render_demo_frames(plan: DemoPlan) -> dict[str, FrameSet]:
    """Per tracker camera of the demo: its frames over the plan's scenario span, rendered
    by the simulator core (that camera alone, depth only)."""
    cell, raw = _demo_services()
    sim_settings = _sim_settings(cell)
    out = {}
    for cam_name in sorted(set(tracker_cameras(raw).values())):
        spec = next(c for c in sim_settings.cameras if c.name == cam_name)
        spec = msgspec.structs.replace(spec, render_rgb=False)
        settings = msgspec.structs.replace(sim_settings, cameras=(spec,))
        sim = CellSim(settings, CONFIGS)
        frames = FrameSet(
            people=len(settings.people),
            cameras=(spec,),
            joint_names=sim.joint_names,
            q_home_rad=tuple(settings.q_home_rad),
        )
        frames.frames[cam_name] = []
        first_ns = sim.start_ns + int(plan.frames_from_s * 1e9)
        sim.render_frames = False  # the world moves to the span's start unrendered
        for o in run(sim, plan.frames_from_s + plan.frames_s) or []:
            sim.render_frames = sim.now_ns >= first_ns - int(1e9 / spec.fps)
            msg = o.msg
            if (
                isinstance(msg, RawImage)
                and o.stream.endswith("/depth")
                and msg.stamp_ns >= first_ns
            ):
                frames.frames[cam_name].append(msg)
        out[cam_name] = frames
    return out


def demo_baseline(plan: DemoPlan) -> dict[str, list[float]]:
    """Per tracker camera: decode + track + skeleton message + supervisor cycle per
    frame of its rendered frames, in this process at the camera's rate, ms."""
    cell, _ = _demo_services()
    safety = _safety_config(cell)
    out = {}
    for cam, frames in render_demo_frames(plan).items():
        fps = frames.cameras[0].fps
        warm = min(len(frames) // 2, round(2 * fps))
        base = in_process(frames, (cam,), CONFIGS, warm, paced=True, fps=fps, safety=safety)
        out[cam] = [
            t + s for t, s in zip(base.tracker_ms[cam], base.supervisor_ms[cam], strict=True)
        ]
    return out


class _Heartbeats:
    def __init__(self) -> None:
        self.last: dict[str, Heartbeat] = {}
        self.lock = threading.Lock()

    def __call__(self, _key: str, hb: Heartbeat) -> None:
        with self.lock:
            self.last[hb.service] = hb


def measure_demo_cell(plan: DemoPlan) -> DemoCellResult:
    """Launch the demo's cell, measure it for ``plan.measure_s`` once it is up, stop it
    and read its recording."""
    from tools.bench.bus_bench import free_tcp_port

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        path = _write_config(folder, endpoint)
        cell = load_cell_config(path)
        raw = tomllib.loads(path.read_text())["services"]
        trackers = tracker_cameras(raw)
        host = cell.hosts[0]
        critical = [s for s in host.services if _kind(cell, s) in ("skeleton", "safety_supervisor")]
        beats = _Heartbeats()
        t_launch = time.monotonic()
        _say(f"the demo's cell ({len(host.services)} services): waiting for it to be up")
        with PipelineCell(path, folder / "logs", host=host.name, warm_up=True):
            bus = connect(cell.bus_for(host), endpoint, 120.0, cell_id=cell.cell.id)
            try:
                bus.subscribe(bus.key("health/*"), Heartbeat, beats)
                deadline = time.monotonic() + plan.ready_limit_s
                while True:
                    with beats.lock:
                        last = dict(beats.last)
                    up = all(s in last for s in host.services) and all(
                        last[s].status == "ok" for s in critical
                    )
                    if up:
                        break
                    if time.monotonic() > deadline:
                        bad = {
                            s: (hb.status, hb.detail) for s, hb in last.items() if hb.status != "ok"
                        }
                        missing = [s for s in host.services if s not in last]
                        raise RuntimeError(
                            f"the demo cell was not up after {plan.ready_limit_s:.0f} s: "
                            f"no heartbeat from {missing}, not ok: {bad}"
                        )
                    time.sleep(0.2)
                waited = time.monotonic() - t_launch
                _say(f"the demo's cell is up after {waited:.0f} s; {plan.measure_s:.0f} s measured")
                t0 = time.time_ns()
                time.sleep(plan.measure_s)
                t1 = time.time_ns()
                time.sleep(1.0)  # the window's last frames reach their overrides
            finally:
                bus.close()
        result = _read(folder / "recording.mcap", trackers, t0, t1)
    result.waited_s = waited
    restarted = [s for s, c in result.cost.items() if c["processes"] > 1]
    if restarted:
        raise RuntimeError(f"the demo cell's {restarted} restarted during the benchmark")
    return result


def _read(recording: Path, trackers: dict[str, str], t0: int, t1: int) -> DemoCellResult:
    """The window [t0, t1) (wall clock, ns) of the cell's recording."""
    codec = Codec()
    lat = FrameLatency(trackers)
    cost = ServiceCost()
    for m in RecordingReader(recording).messages():
        stream = m.key.split("/", 2)[2] if m.key.count("/") >= 2 else m.key
        if stream == "safety/speed_override":
            lat.on_override(
                codec.decode(m.data, SpeedOverride, m.encoding).skeletons_stamp_ns, m.log_time_ns
            )
        elif stream == "human/skeletons":
            sk = codec.decode(m.data, Skeletons, m.encoding)
            lat.on_skeletons(sk.source, sk.stamp_ns, m.log_time_ns)
        elif stream.startswith("camera/") and stream.endswith("/camera_info"):
            info = codec.decode(m.data, CameraInfo, m.encoding)
            lat.on_camera_info(stream.split("/")[1], info.stamp_ns, m.log_time_ns)
        elif stream.startswith("health/") and t0 <= m.log_time_ns < t1:
            cost.on_heartbeat(codec.decode(m.data, Heartbeat, m.encoding))
    out = DemoCellResult(window_s=(t1 - t0) / 1e9, cost=cost.report())
    for cam, got in lat.per_camera_ms(t0, t1).items():
        out.published_ms[cam] = got["published"]
        out.sensor_ms[cam] = got["sensor"]
        out.unanswered[cam] = got["unanswered"]
        out.tracked[cam] = got["tracked"]
        out.frames[cam] = got["frames"]
    return out


def _p(values: list[float], q: float) -> float:
    return percentile(sorted(values), q) if values else float("nan")


def report_demo_cell(
    report: BenchReport, result: DemoCellResult, baseline: dict[str, list[float]]
) -> None:
    """Add the ``pipeline.demo_cell_*`` rows."""
    busy = ", ".join(
        f"{s} {c['cpu_s_per_s']:.2f}"
        for s, c in sorted(result.cost.items(), key=lambda kv: -(kv[1]["cpu_s_per_s"] or 0.0))
        if c["cpu_s_per_s"] is not None
    )
    for k, cam in enumerate(sorted(result.published_ms)):
        lat, sensor, base = result.published_ms[cam], result.sensor_ms[cam], baseline.get(cam, [])
        note = (
            f"the demo's cell (up {result.waited_s:.0f} s after its launch), "
            f"{result.window_s:.0f} s: camera {cam}'s frame published (its "
            f"camera_info at the recorder) -> first override at the recorder, "
            f"{len(lat)} frames; from the sensor stamp p50 {_p(sensor, 0.5):.1f}, "
            f"p99 {_p(sensor, 0.99):.1f} ms; baseline the demo's frames through the same "
            "cores in one process at the camera rate"
        )
        if k == 0:
            note += f"; CPU s/s over the window: {busy}"
        report.add(
            Metric(
                f"pipeline.demo_cell_latency_p50_ms_{cam}",
                _p(lat, 0.5),
                "ms",
                note=note,
                baseline=_p(base, 0.5),
            )
        )
        report.add(
            Metric(
                f"pipeline.demo_cell_latency_p99_ms_{cam}",
                _p(lat, 0.99),
                "ms",
                note=f"max {max(lat, default=float('nan')):.1f} ms",
                baseline=_p(base, 0.99),
            )
        )
        report.add(
            Metric(
                f"pipeline.demo_cell_frames_dropped_{cam}",
                float(result.frames[cam] - result.tracked[cam]),
                "frames",
                note=f"of {result.frames[cam]} published, not tracked; "
                f"{result.unanswered[cam]} tracked but no override reached them",
            )
        )


def differences_text() -> str:
    """:func:`cell_differences` as printed by the bench."""
    return "\n".join(
        ["this bench's cell (tools.bench.pipeline_cell) against the demo's (configs/demo.toml):"]
        + [f"  - {line}" for line in cell_differences()]
    )
