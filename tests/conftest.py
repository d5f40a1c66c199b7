"""Shared fixtures: paths, the real data folder, free ports, cell configs, bus clients."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from bus import BusConfig, ZenohBus
from configs import CONFIGS_DIR

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO_ROOT.parent / "shared" / "data"
_CHECKOUT = pytest.StashKey[dict[str, tuple[int, int]]]()


def _checkout_state() -> dict[str, tuple[int, int]]:
    """What the suite must not change in the checkout: every file under ``out/`` (a
    user's demo results, bench tables) and every file git sees as changed or new
    (anything a test wrote beside the sources), with its size and mtime."""
    paths: set[Path] = set()
    out = REPO_ROOT / "out"
    if out.is_dir():
        paths.update(p for p in out.rglob("*") if p.is_file())
    try:
        listed = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=all", "-z"],
            cwd=REPO_ROOT, capture_output=True, text=True, timeout=30, check=True,
        ).stdout  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        listed = ""  # not a git checkout: out/ alone is watched
    for entry in listed.split("\0"):
        if len(entry) > 3:
            paths.add(REPO_ROOT / entry[3:])
    state = {}
    for p in paths:
        with contextlib.suppress(OSError):
            st = p.stat()
            state[str(p.relative_to(REPO_ROOT))] = (st.st_size, st.st_mtime_ns)
    return state


def _is_xdist_worker(config: pytest.Config) -> bool:
    return hasattr(config, "workerinput")  # the controller watches for all of them


def pytest_configure(config: pytest.Config) -> None:
    # The launchers' host locks (services/launcher/host_claim.py) of this test process:
    # a cell launched by a test never meets one the person runs, or another worker's.
    run_dir = tempfile.mkdtemp(prefix="hricell-test-run-")
    os.environ["HRICELL_RUN_DIR"] = run_dir
    config.add_cleanup(lambda: shutil.rmtree(run_dir, ignore_errors=True))


def pytest_sessionstart(session: pytest.Session) -> None:
    if not _is_xdist_worker(session.config):
        session.config.stash[_CHECKOUT] = _checkout_state()


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    before = session.config.stash.get(_CHECKOUT, None)
    if before is None or session.config.option.collectonly:
        return
    after = _checkout_state()
    changed = sorted(k for k in before.keys() | after.keys() if before.get(k) != after.get(k))
    if changed:
        print(
            f"\nthe test suite changed the checkout (tests write only into their temporary "
            f"folders): {', '.join(changed[:20])}",
            file=sys.stderr,
        )
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--soak-minutes",
        type=float,
        default=30.0,
        help="how long the soak tests (make soak) run, minutes",
    )


@pytest.fixture
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture
def shared_data() -> Path:
    """../shared/data beside the repository; tests that need it skip without it."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder {SHARED_DATA} is absent (it sits beside the repository)")
    return SHARED_DATA


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def write_config(tmp_path: Path) -> Callable[[str, str], Path]:
    """Write a TOML config (dedented) into the test's folder; returns its path.

    A cell's usual text comes from ``tests/cells.py``'s ``cell_toml``."""

    def write(text: str, name: str = "cell.toml") -> Path:
        p = tmp_path / name
        p.write_text(textwrap.dedent(text))
        return p

    return write


@pytest.fixture
def client_bus() -> Iterator[Callable[..., ZenohBus]]:
    """Open ZenohBus sessions connected to an endpoint; closed after the test."""
    opened: list[ZenohBus] = []

    def open_bus(cell: str, endpoint: str, mode: str = "peer") -> ZenohBus:
        b = ZenohBus(BusConfig(mode=mode, connect=(endpoint,), listen=()), cell)  # type: ignore[arg-type]
        opened.append(b)
        return b

    yield open_bus
    for b in opened:
        b.close()


def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``predicate`` until true; fail the test naming ``what`` otherwise."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def hricell(*args: str, **kw: object) -> subprocess.Popen[bytes]:
    """Start ``hricell ARGS`` as a separate process (the console script's module)."""
    return subprocess.Popen(
        [sys.executable, "-m", "tools.cli", *args],
        cwd=REPO_ROOT,
        **kw,  # type: ignore[call-overload]
    )


def write_kinect_v1(path: Path, frames: int = 300, dt_us: int = 33_333) -> Path:
    """A synthetic MSRC-12-layout skeleton file: a person at 2.5 m raising an arm.

    The first 5 frames have no skeleton (all zeros), as in the real recordings.
    """
    import math

    from sensors import KINECT_V1_JOINTS

    base = {
        "spine_base": (0.0, 0.0),
        "spine_mid": (0.0, 0.1),
        "spine_shoulder": (0.0, 0.45),
        "head": (0.0, 0.62),
        "shoulder_left": (-0.18, 0.4),
        "elbow_left": (-0.22, 0.15),
        "wrist_left": (-0.24, -0.05),
        "hand_left": (-0.25, -0.12),
        "shoulder_right": (0.18, 0.4),
        "elbow_right": (0.22, 0.15),
        "wrist_right": (0.24, -0.05),
        "hand_right": (0.25, -0.12),
        "hip_left": (-0.1, -0.05),
        "knee_left": (-0.1, -0.5),
        "ankle_left": (-0.1, -0.9),
        "foot_left": (-0.1, -0.95),
        "hip_right": (0.1, -0.05),
        "knee_right": (0.1, -0.5),
        "ankle_right": (0.1, -0.9),
        "foot_right": (0.1, -0.95),
    }
    lines = []
    for i in range(frames):
        t = 600_000_000 + i * dt_us
        if i < 5:
            lines.append(" ".join([str(t)] + ["0"] * 80))
            continue
        lift = 0.5 * (1 - math.cos(2 * math.pi * i / 90))
        vals = [str(t)]
        for name in KINECT_V1_JOINTS:
            x, y = base[name]
            if name in ("wrist_right", "hand_right", "elbow_right"):
                y += lift * (0.9 if name != "elbow_right" else 0.4)
            vals += [f"{x:.6f}", f"{y:.6f}", f"{2.5:.6f}", "1.000000"]
        lines.append(" ".join(vals))
    path.write_text("\n".join(lines) + "\n")
    return path


def copy_robot(folder: Path, name: str = "arm.toml") -> Path:
    """The reference robot description copied to ``folder/robots/name`` (a cell's own)."""
    robots = folder / "robots"
    robots.mkdir(exist_ok=True)
    target = robots / name
    target.write_text((CONFIGS_DIR / "robots/lrmate200ib_opw.toml").read_text())
    return target


@contextlib.contextmanager
def launched_cell(config: Path, log_dir: Path, host: str = "a") -> Iterator[None]:
    """``hricell launch`` of ``config``'s ``host`` for the block, then SIGINT (kill if stuck)."""
    launcher = hricell(
        "launch", "--config", str(config), "--host", host, "--log-dir", str(log_dir),
        stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        yield
    finally:
        stop_launchers([launcher])


def stop_launchers(launchers: list[subprocess.Popen[bytes]], timeout_s: float = 30.0) -> None:
    """SIGINT every launcher still running (they stop their services), then wait for
    each; kill one that does not stop within ``timeout_s``."""
    for p in launchers:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in launchers:
        try:
            p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(10)
