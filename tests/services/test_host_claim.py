"""One instance of a cell per host (issue 26, row 7): a second launch or demo of a cell
running here, or a router port another process holds, is refused with one clear line
before anything starts, and nothing of the running cell or the last demo is touched."""

from __future__ import annotations

import fcntl
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from configs import CONFIGS_DIR
from services.cellconfig import load_cell_config
from services.launcher.host_claim import HostTakenError, claim_hosts

from ..cells import cell_toml
from ..conftest import REPO_ROOT, hricell, stop_launchers, wait_until


def _cell(port: int) -> str:
    return cell_toml("claim", f"tcp/127.0.0.1:{port}", {"health_monitor": "expect = []"})


def test_a_host_is_claimed_once_and_free_again_when_released(
    tmp_path: Path, port: int, write_config: Callable[..., Path]
) -> None:
    cell = load_cell_config(write_config(_cell(port)))
    run = tmp_path / "run"
    with claim_hosts(cell, list(cell.hosts), run):
        with pytest.raises(HostTakenError) as info:
            claim_hosts(cell, list(cell.hosts), run)
        assert info.value.holder == os.getpid()
        assert f"already runs on host 'a' here (launcher pid {os.getpid()})" in str(info.value)
        assert str(run / "claim@a.lock") in str(info.value)
    claim_hosts(cell, list(cell.hosts), run).release()  # free again


def test_a_lock_left_by_a_killed_launcher_is_not_in_the_way(
    tmp_path: Path, port: int, write_config: Callable[..., Path]
) -> None:
    cell = load_cell_config(write_config(_cell(port)))
    run = tmp_path / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c", (
            "import sys, time\n"
            "from services.cellconfig import load_cell_config\n"
            "from services.launcher.host_claim import claim_hosts\n"
            f"c = load_cell_config({str(cell.path)!r})\n"
            f"claim = claim_hosts(c, list(c.hosts), __import__('pathlib').Path({str(run)!r}))\n"
            "print('held', flush=True)\n"
            "time.sleep(60)\n"
        )],
        cwd=REPO_ROOT, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        with pytest.raises(HostTakenError) as info:
            claim_hosts(cell, list(cell.hosts), run)
        assert info.value.holder == holder.pid
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(10)
        if holder.stdout is not None:
            holder.stdout.close()
    assert (run / "claim@a.lock").read_text().strip() == str(holder.pid)  # left behind
    with claim_hosts(cell, list(cell.hosts), run):
        assert (run / "claim@a.lock").read_text().strip() == str(os.getpid())


def test_a_router_port_held_by_another_process_is_named(
    port: int, write_config: Callable[..., Path], tmp_path: Path
) -> None:
    cell = load_cell_config(write_config(_cell(port)))
    with socket.socket() as other:
        other.bind(("127.0.0.1", port))
        other.listen()
        with pytest.raises(HostTakenError) as info:
            claim_hosts(cell, list(cell.hosts), tmp_path / "run")
    assert str(info.value).startswith("hosts[0].router.listen[0]: ")
    assert f"tcp/127.0.0.1:{port} is in use by another process" in str(info.value)
    # Nothing stays locked after a refused claim.
    claim_hosts(cell, list(cell.hosts), tmp_path / "run").release()


def _router_pids(first: subprocess.Popen[bytes]) -> set[int]:
    import psutil

    return {c.pid for c in psutil.Process(first.pid).children(recursive=True)}


@pytest.mark.timeout(120)
def test_launching_a_running_cell_again_is_refused_and_the_first_runs_on(
    port: int, write_config: Callable[..., Path]
) -> None:
    cfg = write_config(_cell(port))
    first = hricell(
        "launch", "--config", str(cfg), "--host", "a", "--no-warm-up",
        stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        wait_until(lambda: len(_router_pids(first)) >= 2, 60, "the first cell's processes")
        before = _router_pids(first)
        second = subprocess.run(
            [sys.executable, "-m", "tools.cli", "launch", "--config", str(cfg), "--host", "a",
             "--no-warm-up"],
            cwd=REPO_ROOT, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert second.returncode == 2, second.stderr[-2000:]
        lines = second.stderr.strip().splitlines()
        assert len(lines) == 1, second.stderr
        assert "claim@a.lock" in lines[0] and f"launcher pid {first.pid}" in lines[0], lines
        time.sleep(1.0)
        assert first.poll() is None and _router_pids(first) == before  # untouched
    finally:
        stop_launchers([first])


def test_a_demo_of_a_cell_running_here_leaves_the_last_run_alone(tmp_path: Path) -> None:
    # The demo cell's host held as a running launcher holds it (its pid in the file).
    run = Path(os.environ["HRICELL_RUN_DIR"])
    run.mkdir(parents=True, exist_ok=True)
    cell = load_cell_config(CONFIGS_DIR / "demo.toml")
    lock = run / f"{cell.cell.id}@{cell.hosts[0].name}.lock"
    out = tmp_path / "demo"
    out.mkdir()
    (out / "report.json").write_text('{"last": "run"}')
    with open(lock, "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        f.write(f"{os.getpid()}\n")
        f.flush()
        r = subprocess.run(
            [sys.executable, "-m", "tools.cli", "demo", "--duration", "5", "--out", str(out)],
            cwd=REPO_ROOT, capture_output=True, text=True, timeout=100,
        )  # fmt: skip
    assert r.returncode == 2, r.stderr[-2000:]
    assert f"already runs on host {cell.hosts[0].name!r} here" in r.stderr, r.stderr
    assert [p.name for p in out.iterdir()] == ["report.json"]  # nothing moved or written
    assert (out / "report.json").read_text() == '{"last": "run"}'
