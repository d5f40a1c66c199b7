"""``hricell demo``: run the demo cell through the launcher, record it, and summarise it.

What runs today is the foundation: a per-host zenoh router, the health
monitor, and a real recorded Kinect skeleton stream played onto the bus, all
as separate processes started by the launcher users use, recorded to MCAP by
a separate ``hricell record`` process. The gesture-driven assembly of the demo
issue builds on this.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

from bus import ZenohBus
from bus.mcap_reader import RecordingReader
from bus.messages import HealthSummary, Skeletons
from services.cellconfig import load_cell_config
from services.launcher import Launcher
from services.runtime import install_stop_handlers, setup_logging

__all__ = ["run_demo"]


def run_demo(config: Path, duration_s: float, out_dir: Path) -> int:
    """Run the cell in ``config`` for ``duration_s`` and write ``out_dir/report.json``.

    Returns:
        0 if every service was healthy at the end and the recording is intact, else 1.
    """
    logger = setup_logging("demo", "all")
    cell = load_cell_config(config)
    out_dir.mkdir(parents=True, exist_ok=True)
    recording = out_dir / "recording.mcap"
    launcher = Launcher(cell, list(cell.hosts), logger, log_dir=out_dir / "logs")
    stop = threading.Event()
    install_stop_handlers(stop)
    host = cell.hosts[0]
    watcher = ZenohBus(cell.bus_for(host), cell.cell.id, logger=logger)
    last_health: list[HealthSummary] = []
    people = [0]
    watcher.subscribe(
        watcher.key("monitor/health"), HealthSummary, lambda _k, m: last_health.append(m)
    )
    watcher.subscribe(
        watcher.key("human/skeletons"),
        Skeletons,
        lambda _k, m: people.__setitem__(0, len(m.people)),
    )
    recorder: subprocess.Popen[bytes] | None = None
    t0 = time.monotonic()
    try:
        launcher.start()
        recorder = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "services.cli",
                "record",
                "--out",
                str(recording),
                "--force",
                "--config",
                str(config),
                "--host",
                host.name,
            ],
            stderr=open(out_dir / "logs" / "record.log", "ab"),  # noqa: SIM115
        )
        next_print = 0.0
        while not stop.is_set():
            elapsed = time.monotonic() - t0
            if elapsed >= duration_s:
                break
            launcher.poll()
            if elapsed >= next_print:
                h = last_health[-1] if last_health else None
                healthy = sum(s.healthy for s in h.services) if h else 0
                total = len(h.services) if h else 0
                print(
                    f"t={elapsed:5.1f}s  services healthy {healthy}/{total}  "
                    f"people tracked {people[0]}",
                    flush=True,
                )
                next_print += 2.0
            stop.wait(0.05)
    finally:
        final = last_health[-1] if last_health else None
        if recorder is not None:
            recorder.terminate()
            recorder.wait(timeout=10)
        launcher.stop()
        watcher.close()
    summary = RecordingReader(recording).summarize()
    services = {
        s.service: {"healthy": s.healthy, "status": s.status, "restarts": s.restarts}
        for s in (final.services if final else ())
    }
    report = {
        "duration_s": round(time.monotonic() - t0, 3),
        "services": services,
        "recording": {
            "file": str(recording),
            "messages": summary.messages,
            "per_key": summary.per_key,
            "duration_s": summary.duration_s,
            "damage": summary.damage,
        },
    }
    (out_dir / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    print(f"recording: {recording} ({summary.messages} messages, {summary.duration_s:.1f} s)")
    for key in sorted(summary.per_key):
        print(f"  {key:<45} {summary.per_key[key]:>6}")
    print(f"report: {out_dir / 'report.json'}")
    ok = bool(services) and all(s["healthy"] for s in services.values()) and not summary.damage
    return 0 if ok else 1
