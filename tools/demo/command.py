"""``hricell demo``: the gesture-driven collaborative assembly in the simulated cell.

The whole cell is started by the launcher users use (every service its own OS
process on the zenoh bus, the simulator as cameras, robot and person), watched on
the bus while it runs (elapsed time, speed override, separation, people, events),
recorded to MCAP by the cell's recorder service, and then summarised from the
recording: ``report.json``, ``report.html`` and ``demo.png`` in the output folder.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
import threading
import time
import tomllib
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.live import Live
from rich.table import Table

from bus import ConfigError, ZenohBus
from bus.messages import ArEvent, GestureEvent, HealthSummary, RobotStatus, Skeletons, SpeedOverride
from kinematics import load_robot_config
from safety import load_safety_config
from services.cellconfig import CellConfig, load_cell_config
from services.launcher import Launcher
from services.launcher.host_claim import HostClaim, claim_hosts
from services.runtime import install_stop_handlers, setup_logging
from tools.demo.config import SCENARIOS, demo_config
from tools.demo.cost import COST_COLUMNS, cost_rows, cost_total_row
from tools.demo.latency import tracker_cameras
from tools.demo.report import analyse, write_report
from tools.warm_up import warm_up

__all__ = ["RUN_OUTPUTS", "run_demo"]


class _Watch:
    """What the console shows, fed from the bus."""

    def __init__(self) -> None:
        self.override: SpeedOverride | None = None
        self.status: RobotStatus | None = None
        self.health: HealthSummary | None = None
        self.people = 0
        self.events: list[str] = []
        self.lock = threading.Lock()
        #: When (monotonic s) the first summary found every service healthy.
        self.ready_at: float | None = None
        #: The health summaries from then on, until the run ended.
        self.summaries: list[HealthSummary] = []
        self.ended = False

    def on_health(self, h: HealthSummary) -> None:
        self.health = h
        if self.ready_at is None and h.all_healthy:
            self.ready_at = time.monotonic()
        if self.ready_at is not None:
            with self.lock:
                if not self.ended:
                    self.summaries.append(h)

    def end(self) -> None:
        """The run is over: summaries from now on (services stopping) are not its."""
        with self.lock:
            self.ended = True

    def health_rows(self) -> dict[str, dict[str, Any]]:
        """Each service's health over the run from the moment the cell was ready: its
        share of healthy summaries, and whether it was healthy at the end, which is
        the majority of the last :data:`END_SUMMARIES` summaries (one summary catches
        one instant: a single late step on a busy machine is not how a run ended)."""
        with self.lock:
            summaries = list(self.summaries)
        rows: dict[str, dict[str, Any]] = {}
        last = summaries[-END_SUMMARIES:]
        for name in sorted({s.service for h in summaries for s in h.services}):
            seen = [s for h in summaries for s in h.services if s.service == name]
            at_end = [s for h in last for s in h.services if s.service == name]
            rows[name] = {
                "healthy": 2 * sum(s.healthy for s in at_end) > len(at_end),
                "status": seen[-1].status,
                "restarts": seen[-1].restarts,
                "healthy_share": round(sum(s.healthy for s in seen) / len(seen), 3),
            }
        return rows

    def event(self, text: str) -> None:
        with self.lock:
            self.events = [*self.events[-5:], text]

    def table(self, elapsed: float | None, duration: float) -> Table:
        title = (
            "hricell demo  waiting for the cell to be ready"
            if elapsed is None
            else f"hricell demo  {elapsed:5.1f} / {duration:.0f} s"
        )
        t = Table(title=title, show_header=False)
        ov, st, h = self.override, self.status, self.health
        scale = "-" if ov is None else f"{ov.scale:.2f}" + (" STOP" if ov.stop else "")
        sep = "-" if ov is None or ov.separation_m is None else f"{ov.separation_m:.2f} m"
        sp = (
            "-"
            if ov is None or ov.protective_distance_m is None
            else f"{ov.protective_distance_m:.2f} m"
        )
        t.add_row("speed override", scale)
        t.add_row("separation / S_p", f"{sep} / {sp}")
        t.add_row("people tracked", str(self.people))
        t.add_row("robot task", "-" if st is None else st.task or "idle")
        if h is not None:
            ok = sum(s.healthy for s in h.services)
            t.add_row("services healthy", f"{ok}/{len(h.services)}")
            if elapsed is None:
                t.add_row("not ready", _not_ready(h))
        with self.lock:
            for e in self.events:
                t.add_row("event", e)
        return t


#: Health summaries (1 s apart by default) whose majority says how a service ended.
END_SUMMARIES = 5

#: The files of a run in its folder; the previous run's are moved to ``previous/``.
RUN_OUTPUTS = (
    "recording.mcap",
    "ar_session.json",
    "report.json",
    "report.html",
    "demo.png",
    "scene.png",
    "foxglove_layout.json",
    "cell.toml",
    "logs",
)


def _keep_previous_run(out_dir: Path) -> None:
    """Move the last run's outputs into ``out_dir/previous/`` (replacing an older one)."""
    old = [out_dir / n for n in RUN_OUTPUTS if (out_dir / n).exists()]
    if not old:
        return
    previous = out_dir / "previous"
    if previous.exists():
        shutil.rmtree(previous)
    previous.mkdir()
    for path in old:
        path.rename(previous / path.name)


def _prepare(
    config: Path, out_dir: Path, viewer: bool, run_dir: Path | None = None
) -> tuple[Path, CellConfig, HostClaim]:
    """Check the run's cell config and claim its hosts (``run_dir``: see
    :func:`run_demo`; None: no lock) before anything in ``out_dir`` is touched; then
    keep the last run beside the new one and write the config into ``out_dir``."""
    with tempfile.TemporaryDirectory(prefix="hricell-demo-") as tmp:
        candidate = demo_config(config, out_dir, viewer, Path(tmp) / "cell.toml")
        try:
            checked = load_cell_config(candidate)
        except ConfigError as exc:
            if exc.file != str(candidate):
                raise
            # The written file keeps the fields of the one the person wrote: name theirs.
            raise ConfigError(str(config), exc.field, exc.problem) from None
    claim = (
        claim_hosts(checked, list(checked.hosts), run_dir) if run_dir is not None else HostClaim()
    )
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        _keep_previous_run(out_dir)
        cell_path = demo_config(config, out_dir, viewer)
        return cell_path, load_cell_config(cell_path), claim
    except BaseException:
        claim.release()
        raise


def _not_ready(h: HealthSummary | None) -> str:
    if h is None:
        return "no health summary yet"
    rows = [s for s in h.services if not s.healthy]
    return ", ".join(f"{s.service} ({s.status})" for s in rows) or "-"


def _story_missing(r: dict[str, Any]) -> list[str]:
    """What of the demo's story did not happen in the run (empty: all of it did)."""
    missing = []
    if not r["tracking"]["skeleton_frames"]:
        missing.append("nobody was tracked")
    if r["safety"]["slowdowns"] + r["safety"]["stops"] == 0:
        missing.append("the robot never slowed down or stopped for the person")
    if r["assembly"]["virtual_parts_placed"] == 0:
        missing.append("no virtual part was placed by gesture")
    if r["assembly"]["real_parts_placed"] == 0:
        missing.append("no real part was placed in the fixture")
    return missing


def run_demo(
    config: Path,
    duration_s: float,
    out_dir: Path,
    scenario: str | None = None,
    viewer: bool = False,
    picture: Path | None = None,
    ready_timeout_s: float = 180.0,
    run_dir: Path | None = None,
) -> int:
    """Run the demo cell for ``duration_s`` of cell time and write its report into
    ``out_dir`` (the last run there is kept in ``out_dir/previous/``).

    Args:
        config: The cell config (``configs/demo.toml``); ``scenario`` picks another one
            of :data:`SCENARIOS` from the same folder.
        duration_s: Cell time to run, seconds, counted from the moment the cell is
            ready (every service healthy: the trackers' first frames are through);
            the scenario starts then too.
        out_dir: Output folder (recording, report, logs).
        scenario: A scenario name.
        viewer: Also run the 3D viewer.
        picture: Also write the report's picture here (the README's, docs/demo.png).
        ready_timeout_s: How long the cell may take to become ready.
        run_dir: Where launchers keep their host locks
            (:func:`services.launcher.host_claim.default_run_dir`); a cell already
            running on this machine, or a router port taken, is refused before
            anything in ``out_dir`` is touched.

    Returns:
        0 if the cell became ready, the story happened (people tracked, the robot
        slowed or stopped for them, a virtual and a real part placed), every service
        was healthy at the end and the safety check found no violation, else 1.
    """
    if scenario is not None:
        config = config.parent / SCENARIOS[scenario]
    logger = setup_logging("demo", "all")
    cell_path, cell, claim = _prepare(config, out_dir, viewer, run_dir)
    with claim:
        return _run_cell(
            config, cell_path, cell, duration_s, out_dir, picture, ready_timeout_s, logger
        )


def _run_cell(
    config: Path,
    cell_path: Path,
    cell: CellConfig,
    duration_s: float,
    out_dir: Path,
    picture: Path | None,
    ready_timeout_s: float,
    logger: logging.Logger,
) -> int:
    """Launch the prepared cell, wait for it to be ready, run it, report (see
    :func:`run_demo`)."""
    raw = tomllib.loads(cell_path.read_text())["services"]
    console = Console()
    launcher = Launcher(cell, list(cell.hosts), logger, log_dir=out_dir / "logs")
    stop = threading.Event()
    install_stop_handlers(stop, hurry=launcher.hurry)
    watch = _Watch()
    bus = ZenohBus(cell.bus_for(cell.hosts[0]), cell.cell.id, logger=logger)
    bus.subscribe(
        bus.key("safety/speed_override"), SpeedOverride, lambda _k, m: setattr(watch, "override", m)
    )
    bus.subscribe(bus.key("robot/status"), RobotStatus, lambda _k, m: setattr(watch, "status", m))
    bus.subscribe(bus.key("monitor/health"), HealthSummary, lambda _k, m: watch.on_health(m))
    bus.subscribe(
        bus.key("human/skeletons"), Skeletons, lambda _k, m: setattr(watch, "people", len(m.people))
    )
    bus.subscribe(
        bus.key("human/gestures"),
        GestureEvent,
        lambda _k, m: watch.event(f"gesture {m.gesture} ({m.hand})"),
    )
    bus.subscribe(
        bus.key("ar/events"),
        ArEvent,
        lambda _k, m: watch.event(f"virtual {m.part}: {m.kind} {m.reason}"),
    )
    console.print(f"hricell demo: {config.name}, {duration_s:.0f} s of cell time, output {out_dir}")
    # Compiled kernels are compiled once here, not by every service at once at start.
    console.print(f"compiled kernels ready in {warm_up(cell, cell_path.parent):.1f} s")
    failure: str | None = None
    try:
        t_launch = time.monotonic()
        launcher.start()
        with Live(watch.table(None, duration_s), console=console, refresh_per_second=2) as live:
            while not stop.is_set():
                launcher.poll()
                ready = watch.ready_at
                if ready is None and time.monotonic() - t_launch > ready_timeout_s:
                    failure = (
                        f"the cell was not ready {ready_timeout_s:.0f} s after it started: "
                        f"not healthy: {_not_ready(watch.health)}"
                    )
                    break
                elapsed = None if ready is None else time.monotonic() - ready
                if elapsed is not None and elapsed >= duration_s:
                    break
                live.update(watch.table(elapsed, duration_s))
                stop.wait(0.25)
        if watch.ready_at is not None:
            console.print(f"the cell was ready {watch.ready_at - t_launch:.1f} s after it started")
    finally:
        watch.end()
        launcher.stop()
        bus.close()
    if failure is not None:
        console.print(f"demo failed: {failure}")
        return 1
    if stop.is_set():
        console.print("demo stopped before its end: no report")
        return 1
    assembly = raw.get("assembly", {})
    safety_file = raw["safety"]["config"]
    fig = analyse(
        out_dir / "recording.mcap",
        load_safety_config(safety_file),
        load_robot_config(raw["safety"]["robot"]),
        tuple(assembly.get("fixture_center_m", (0.45, -0.25, 0.12))),  # type: ignore[arg-type]
        float(assembly.get("fixture_half_m", 0.07)),
        raw["ar"]["camera"]["name"],
        tracker_cameras=tracker_cameras(raw),
    )
    # The health over the run and at its end, before the services were told to stop.
    fig.report["services"] = watch.health_rows()
    html_path = write_report(fig, out_dir, picture)
    # Foxglove's layout for the recording (Layout -> Import from file): its scene, the AR
    # overlay, the override's plots
    from scene import cell_layout

    depth_cameras = [c["name"] for c in raw["sim"].get("cameras", ())]
    (out_dir / "foxglove_layout.json").write_text(
        cell_layout(cell.cell.id, [raw["ar"]["camera"]["name"]], depth_cameras)
    )
    # ... and what its 3D panel shows, drawn from the recorded scene alone
    from tools.scene.picture import scene_picture

    scene = scene_picture(out_dir / "recording.mcap", out_dir / "scene.png")
    console.print(f"3D scene at {scene.at_s} s (its slowest moment): {out_dir / 'scene.png'}")
    r = fig.report
    margin = r["safety"]["min_margin_m"]
    console.print(
        f"safety: {r['safety']['violations']} violations, {r['safety']['slowdowns']} slow-downs, "
        f"{r['safety']['stops']} stops, min separation {r['safety']['min_separation_m']} m, "
        + (
            f"min margin S - S_p {margin} m"
            if margin is not None
            else "min margin S - S_p over 1 m (never less while the robot moved)"
        )
    )
    for ep in r["safety"]["violation_episodes"]:
        console.print(
            f"  violation {ep['start_s']}-{ep['end_s']} s ({ep['samples']} joint states): "
            f"separation {ep['min_separation_m']} m under override {ep['override_scale']} "
            f"({ep['override_reason']}), override up to {ep['max_override_age_s']} s and "
            f"truth up to {ep['max_truth_age_s']} s old"
        )
    console.print(
        f"assembly: {r['assembly']['virtual_parts_placed']} virtual parts placed by gesture, "
        f"{r['assembly']['real_parts_placed']} real parts placed in the fixture "
        f"({r['assembly']['real_parts_picked']} picked)"
    )
    ct = r["assembly"]["cycle_time"]
    if ct["with_person_s"] is not None:
        alone = "-" if ct["alone_s"] is None else f"{ct['alone_s']:.1f} s"
        ratio = "" if ct["ratio"] is None else f", {ct['ratio']:.2f}x"
        console.print(
            f"assembly cycle: {ct['with_person_s']:.1f} s with the person walking in and back, "
            f"{alone} with nobody in the cell (the same {ct['moves']} moves{ratio}); "
            f"planned motion bounded {r['safety']['planned_motion_share']} of the decisions "
            "for the person"
        )
    healthy = [n for n, s in r["services"].items() if s["healthy"]]
    console.print(f"services healthy at the end: {len(healthy)}/{len(r['services'])}")
    cost = Table(*COST_COLUMNS, title="what each service cost")
    cost.columns[0].no_wrap = True  # the instance names whole; the figures' headers wrap
    for row in cost_rows(r.get("services_cost", {})):
        cost.add_row(*row)
    if r.get("services_cost"):
        cost.add_section()
        cost.add_row(*cost_total_row(r["services_cost"]), style="bold")
    console.print(cost)
    for name, lat in r.get("latency_ms", {}).items():
        if name.startswith("depth frame -> override"):
            console.print(f"latency {name}: p50 {lat['p50']} ms, p99 {lat['p99']} ms")
    console.print(f"report: {html_path} (and {out_dir / 'report.json'})")
    problems = _story_missing(r)
    if not r["services"] or len(healthy) != len(r["services"]):
        sick = [f"{n} ({s['status']})" for n, s in r["services"].items() if not s["healthy"]]
        problems.append(f"not healthy at the end: {', '.join(sick)}")
    if r["safety"]["violations"]:
        problems.append(f"{r['safety']['violations']} safety violations")
    if problems:
        console.print("demo failed: " + "; ".join(problems))
        return 1
    return 0
