"""The command line: help, record and replay as separate processes, damaged recordings."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from bus import ZenohBus
from bus.mcap_reader import RecordingReader
from bus.mcap_writer import McapRecorder
from bus.messages import JointState
from configs import CONFIGS_DIR

from ..cells import cell_toml
from ..conftest import REPO_ROOT, hricell, wait_until


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", *args],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_help_lists_the_commands() -> None:
    out = _run("--help").stdout
    for command in ("launch", "run", "record", "replay", "bench", "info"):
        assert command in out


def test_urdf_command_writes_a_loadable_file(tmp_path: Path) -> None:
    import pinocchio as pin

    out = tmp_path / "arm.urdf"
    r = _run("urdf", "--robot", str(CONFIGS_DIR / "robots/lrmate200ib_opw.toml"), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert pin.buildModelFromUrdf(str(out)).nq == 6


def test_config_error_is_one_clear_line(tmp_path: Path) -> None:
    bad = tmp_path / "c.toml"
    bad.write_text('[cell]\nid = "x"\n[[hosts]]\nname = "a"\nservices = ["ghost"]\n')
    r = _run("launch", "--config", str(bad), "--host", "a")
    assert r.returncode == 2
    assert f"{bad}:hosts[0].services[0]: no [services.ghost] table" in r.stderr
    assert "Traceback" not in r.stderr


def test_record_and_replay_processes_round_trip(
    tmp_path: Path,
    write_config: Callable[..., Path],
    port: int,
    client_bus: Callable[..., ZenohBus],
) -> None:
    endpoint = f"tcp/127.0.0.1:{port}"
    cfg = write_config(cell_toml("rr", endpoint))
    launcher = hricell("launch", "--config", str(cfg), "--host", "a", stderr=subprocess.DEVNULL)
    out = tmp_path / "r.mcap"
    try:
        bus = client_bus("rr", endpoint)
        recorder = hricell(
            "record",
            "--out",
            str(out),
            "--config",
            str(cfg),
            "--keys",
            "hricell/rr/robot/**",
            stderr=subprocess.DEVNULL,
        )
        # The recorder announces itself with heartbeats on the bus.
        from bus.messages import Heartbeat

        beats: list[Heartbeat] = []
        bus.subscribe(bus.key("health/recorder"), Heartbeat, lambda _k, m: beats.append(m))
        wait_until(lambda: bool(beats), 20, "the recorder's heartbeat")
        sent = []
        for i in range(40):
            msg = JointState(stamp_ns=1_000_000 + i, names=("j1",), position_rad=(i / 10,))
            bus.publish(bus.key("robot/joint_state"), msg)
            sent.append(msg)
            time.sleep(0.01)
        time.sleep(1.0)
        recorder.send_signal(signal.SIGINT)
        assert recorder.wait(timeout=20) == 0
        summary = RecordingReader(out).summarize()
        assert summary.indexed and summary.per_key == {bus.key("robot/joint_state"): 40}

        got: list[JointState] = []
        bus.subscribe(bus.key("robot/joint_state"), JointState, lambda _k, m: got.append(m))
        t0 = time.monotonic()
        r = _run("replay", str(out), "--config", str(cfg), "--rate", "1")
        took = time.monotonic() - t0
        assert r.returncode == 0, r.stderr
        wait_until(lambda: len(got) == 40, 10, "all 40 replayed messages")
        assert got == sent  # payloads, stamps and order untouched
        assert took >= summary.duration_s  # original timing: never faster than recorded
    finally:
        launcher.send_signal(signal.SIGINT)
        launcher.wait(timeout=30)


def test_info_reports_damage_and_keeps_what_came_before(tmp_path: Path) -> None:
    from bus import RawSample

    path = tmp_path / "d.mcap"
    rec = McapRecorder(path, flush_period_s=0.1)
    for i in range(300):
        rec.write(
            RawSample(
                key="hricell/x/robot/joint_state",
                payload=b'{"stamp_ns":%d}' % i,
                encoding="application/json;hricell.JointState",
                received_ns=i + 1,
            )
        )
        rec.maybe_flush(i * 10_000_000)
    rec.close()
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    r = _run("info", str(cut), "--json")
    assert r.returncode == 1
    info = json.loads(r.stdout)
    assert info["damage"] and 0 < info["messages"] < 300
    ok = _run("info", str(path))
    assert ok.returncode == 0 and "300 messages" in ok.stdout


def test_bench_bus_quick_writes_the_documented_shape(tmp_path: Path) -> None:
    out = tmp_path / "b.json"
    r = _run("bench", "bus", "--quick", "--json", str(out))
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    for name in (
        "bus.rtt_p50_us",
        "bus.rtt_p99_us",
        "bus.raw_rtt_p50_us",
        "bus.raw_rtt_p99_us",
        "bus.overhead_ratio",
    ):
        assert doc["metrics"][name]["value"] > 0 and doc["metrics"][name]["unit"]
    assert doc["machine"]["cpus"]
    assert "bus.overhead_ratio" in r.stdout


def test_schemas_command_writes_every_message_schema(tmp_path: Path) -> None:
    from bus.messages import ALL_MESSAGES

    r = _run("schemas", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    written = {p.stem for p in tmp_path.glob("*.json")}
    assert written == set(ALL_MESSAGES)
    assert (
        json.loads((tmp_path / "hricell.Heartbeat.json").read_text())["title"]
        == "hricell.Heartbeat"
    )
    from bus.foxglove_protobuf import schema_of
    from bus.raw_image_protobuf import file_descriptor_set

    fds = sorted(p.stem for p in tmp_path.glob("*.fds"))
    foxglove = ["foxglove.CameraCalibration", "foxglove.CompressedImage", "foxglove.PointCloud"]
    assert fds == [*foxglove, "foxglove.RawImage"]
    assert (tmp_path / "foxglove.RawImage.fds").read_bytes() == file_descriptor_set()
    for name in foxglove:
        assert (tmp_path / f"{name}.fds").read_bytes() == schema_of(name)()


def test_python_dash_m_service_runs_and_stops_cleanly(
    write_config: Callable[..., Path], port: int, client_bus: Callable[..., ZenohBus]
) -> None:
    from bus.messages import Heartbeat
    from services.launcher import wait_for_endpoint

    endpoint = f"tcp/127.0.0.1:{port}"
    cfg = write_config(cell_toml("pm", endpoint, {"mon": 'kind = "health_monitor"'}))
    router = hricell("run", "router_a", "--config", str(cfg), stderr=subprocess.DEVNULL)
    mon = subprocess.Popen(
        [sys.executable, "-m", "services.health_monitor", "--config", str(cfg), "--name", "mon"],
        cwd=REPO_ROOT,
        stderr=subprocess.DEVNULL,
    )
    try:
        assert wait_for_endpoint(endpoint, 20)
        bus = client_bus("pm", endpoint)
        beats: list[Heartbeat] = []
        bus.subscribe(bus.key("health/mon"), Heartbeat, lambda _k, m: beats.append(m))
        wait_until(lambda: bool(beats), 20, "the monitor's heartbeat")
        assert beats[-1].kind == "health_monitor" and beats[-1].pid == mon.pid
        mon.send_signal(signal.SIGTERM)
        assert mon.wait(timeout=20) == 0
        wait_until(lambda: beats[-1].status == "stopping", 5, "its last heartbeat")
    finally:
        for p in (mon, router):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                p.wait(timeout=20)


def test_launch_check_validates_everything_and_starts_nothing(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "launch", "--config", "configs/cell.toml",
         "--host", "all", "--check"],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 0 and "good" in r.stdout, r.stderr
    assert "started" not in r.stderr  # no service was started
    # A file the config refers to is broken: named, exit 2.
    cfg = write_config(
        '[cell]\nid = "k"\n[[hosts]]\nname = "a"\nservices = ["safety"]\n'
        '[services.safety]\nkind = "safety_supervisor"\nrobot = "absent.toml"\n'
        'config = "absent_safety.toml"\n'
    )
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "launch", "--config", str(cfg), "--host", "a",
         "--check"],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2 and "absent" in r.stderr, r.stderr


def test_output_read_by_a_reader_that_leaves_early_is_no_error(tmp_path: Path) -> None:
    from bus import RawSample

    path = tmp_path / "r.mcap"
    rec = McapRecorder(path)
    for i in range(20):
        rec.write(RawSample(f"hricell/x/s{i}/joint_state", b"{}", "application/json;x", i + 1))
    rec.close()
    p = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "info", str(path)],
        cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    assert p.stdout is not None and p.stderr is not None
    p.stdout.close()  # as `| head` does once it has its lines
    err = p.stderr.read().decode()
    p.stderr.close()
    assert p.wait(60) in (0, 141), err
    assert "Traceback" not in err and "BrokenPipe" not in err, err
