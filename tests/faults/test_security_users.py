"""One OS user per service (``[security] users``, docs/security.md): a compromised
service cannot read another identity's key, so it cannot link as the router (which may
forward anything) nor as the supervisor.

The attack it answers: with every process of a host as one user, any service could read
``router_<host>.key`` and open a client session with it; the routers' subject allows a
router's common name to publish anything, so 500 forged overrides reached the robot.
Here the router and the robot run as users of their own under the real launcher, with
their keys given to them by ``hricell certs``; a process as the robot's user (the
compromised service) is refused every other key, and cannot open a session as the
router; the cell still works (the robot, as its own user, applies the supervisor's
override over mutual TLS).

Running processes as other users needs root: without it the test is skipped.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import psutil
import pytest

from bus import ConfigError, ZenohBus
from bus.messages import SpeedOverride
from configs import CONFIGS_DIR
from services.cellconfig import load_cell_config
from services.launcher import check_keys, check_run_as, resolve_users, wait_for_endpoint
from tools.certs.cell import give_keys, make_cell_certs

from ..conftest import REPO_ROOT, free_port, wait_until

pytestmark = pytest.mark.skipif(
    os.geteuid() != 0, reason="running services as other OS users needs root"
)

#: Users and group no account of the machine has: numbers only, nothing to create.
GROUP, ROUTER_UID, ROBOT_UID = 62100, 62101, 62102

CONFIG = """
[cell]
id = "usr"

[security]
certs = "certs"
group = {group}

[security.users]
router_cellpc = {router}
robot = {robot}

[launcher]
heartbeat_period_s = 0.2

[[hosts]]
name = "cellpc"
services = ["robot"]

[hosts.router]
listen = ["{endpoint}"]

[[hosts]]
name = "tests"
services = ["safety"]

[hosts.bus]
connect = ["{endpoint}"]

[services.robot]
kind = "robot"
robot = "{robot_file}"

[services.safety]
kind = "safety_supervisor"
"""

_READ = "import sys; open(sys.argv[1], 'rb').read(); print('read')"

_LINK_AS = """
import json, sys
from bus import ZenohBus
from services.cellconfig import load_cell_config
cell = load_cell_config(sys.argv[1])
try:
    bus = ZenohBus(cell.bus_for(cell.host("cellpc"), sys.argv[2]), "usr")
    print(json.dumps({"linked": bus.wait_connected(5.0)}))
except Exception as exc:
    print(json.dumps({"linked": False, "error": repr(exc)}))
"""


def _python_for_others() -> tuple[str, dict[str, str]]:
    """An interpreter other users can run, with this one's packages: this one if they
    may, else the system's of the same version with this environment's packages on the
    path (a venv of a Python under a private home, such as pyenv's under /root, is
    root's alone; a deployment makes its venv from a Python every service user reads)."""
    site = [p for p in sys.path if p.endswith("site-packages") and sys.prefix in p]
    env = {"PYTHONPATH": os.pathsep.join([*site, str(REPO_ROOT)])}
    system = f"/usr/bin/python{sys.version_info.major}.{sys.version_info.minor}"
    for python, extra in ((sys.executable, {}), (system, env)):
        try:
            subprocess.run(
                [python, "-c", "import zenoh, numba, services.runtime"],
                cwd=REPO_ROOT, user=ROBOT_UID, group=GROUP, extra_groups=[],
                env={**os.environ, **extra, "NUMBA_DISABLE_JIT": "1"},
                capture_output=True, timeout=60, check=True,
            )  # fmt: skip
            return python, extra
        except (OSError, subprocess.CalledProcessError):
            continue
    pytest.skip(f"no Python other users may run: {sys.executable} nor {system}")


@pytest.fixture(scope="module")
def python() -> tuple[str, dict[str, str]]:
    return _python_for_others()


def _as(
    python: tuple[str, dict[str, str]], uid: int, *args: str
) -> subprocess.CompletedProcess[str]:
    """Run python ``args`` as ``uid`` (group GROUP), as a service of that user would."""
    return subprocess.run(
        [python[0], *args],
        cwd=REPO_ROOT,
        user=uid,
        group=GROUP,
        extra_groups=[],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, **python[1], "NUMBA_DISABLE_JIT": "1"},
    )


@pytest.fixture(scope="module")
def cell_dir() -> Iterator[Path]:
    # Not under pytest's own temporary folders: they are readable by root alone.
    root = Path(tempfile.mkdtemp(prefix="hricell-users-"))
    root.chmod(0o755)
    try:
        yield root
    finally:
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="module")
def cell_file(cell_dir: Path) -> Path:
    cfg = cell_dir / "cell.toml"
    robot = CONFIGS_DIR / "robots" / "lrmate200ib_opw.toml"
    cfg.write_text(
        CONFIG.format(
            group=GROUP,
            router=ROUTER_UID,
            robot=ROBOT_UID,
            endpoint=f"tls/127.0.0.1:{free_port()}",
            robot_file=robot,
        )
    )
    cfg.chmod(0o644)
    cell = load_cell_config(cfg)
    make_cell_certs(cell, cell.certs_dir(), dt.datetime.now(dt.UTC))
    assert give_keys(cell, cell.certs_dir()) == []
    return cfg


def test_each_key_is_its_users_alone(cell_file: Path) -> None:
    cell = load_cell_config(cell_file)
    certs = cell.certs_dir()
    owners = {
        p.stem: (p.stat().st_uid, stat.S_IMODE(p.stat().st_mode)) for p in certs.glob("*.key")
    }
    assert owners["router_cellpc"] == (ROUTER_UID, 0o600)
    assert owners["robot"] == (ROBOT_UID, 0o600)
    assert owners["safety"] == (0, 0o600) and owners["ca"] == (0, 0o600)
    run_as = resolve_users(cell)
    check_keys(cell, run_as, ["router_cellpc", "robot", "safety"])  # as the launcher does
    # A key readable by others, or another user's, stops the launch with one line.
    (certs / "safety.key").chmod(0o640)
    with pytest.raises(ConfigError, match=r"safety.key:owner: owned by uid 0 with mode 0640"):
        check_keys(cell, run_as, ["safety"])
    (certs / "safety.key").chmod(0o600)
    os.chown(certs / "robot.key", 0, -1)
    with pytest.raises(ConfigError, match=r"robot runs as uid 62102"):
        check_keys(cell, run_as, ["robot"])
    os.chown(certs / "robot.key", ROBOT_UID, -1)
    # Other users need a launcher that may become them, and a cache they can share.
    with pytest.raises(
        ConfigError, match=r"needs the launcher to run as root \(it runs as uid 1000\)"
    ):
        check_run_as(cell, run_as, 1000, "/some/cache")
    with pytest.raises(ConfigError, match=r"security.users: .*NUMBA_CACHE_DIR"):
        check_run_as(cell, run_as, 0, None)


def test_a_compromised_service_cannot_take_on_the_router_or_the_supervisor(
    cell_file: Path, python: tuple[str, dict[str, str]]
) -> None:
    cell = load_cell_config(cell_file)
    certs = cell.certs_dir()
    # The robot's user reads its own key, and none of the others.
    assert _as(python, ROBOT_UID, "-c", _READ, str(certs / "robot.key")).stdout.strip() == "read"
    for other in ("router_cellpc", "safety", "ca"):
        got = _as(python, ROBOT_UID, "-c", _READ, str(certs / f"{other}.key"))
        assert got.returncode != 0 and "PermissionError" in got.stderr, (other, got.stderr)
    # So a session as the router cannot even be opened by it.
    got = _as(python, ROBOT_UID, "-c", _LINK_AS, str(cell_file), "router_cellpc")
    assert json.loads(got.stdout.strip().splitlines()[-1])["linked"] is False, got


@pytest.fixture(scope="module")
def launched(
    cell_file: Path, cell_dir: Path, python: tuple[str, dict[str, str]]
) -> Iterator[subprocess.Popen[bytes]]:
    cache = cell_dir / "numba"
    seed = os.environ.get("NUMBA_CACHE_DIR")
    if seed and Path(seed).is_dir():
        shutil.copytree(seed, cache)  # the robot's kernels, as the warm-up leaves them
    cell = load_cell_config(cell_file)
    # The launcher as root, on the interpreter its children (other users) can run.
    log = (cell_dir / "launcher.log").open("wb")
    proc = subprocess.Popen(
        [python[0], "-m", "tools.cli", "launch", "--config", str(cell_file),
         "--host", "cellpc", "--log-dir", str(cell_dir / "logs"), "--no-warm-up"],
        cwd=REPO_ROOT,
        env={**os.environ, **python[1], "NUMBA_CACHE_DIR": str(cache)},
        stdout=subprocess.DEVNULL,
        stderr=log,
    )  # fmt: skip
    try:
        endpoint = cell.host("cellpc").router.listen[0]  # type: ignore[union-attr]
        if not wait_for_endpoint(endpoint, timeout_s=30):
            pytest.fail(f"the router never listened: {(cell_dir / 'launcher.log').read_text()}")
        yield proc
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def _children(proc: subprocess.Popen[bytes]) -> dict[str, int]:
    """Each child of the launcher: its ``services.runtime`` instance -> its real uid."""
    out = {}
    for child in psutil.Process(proc.pid).children():
        cmd = child.cmdline()
        if "services.runtime" in cmd:
            out[cmd[cmd.index("services.runtime") + 1]] = child.uids().real
    return out


def test_the_launcher_runs_each_process_as_its_user_and_the_cell_works(
    cell_file: Path, launched: subprocess.Popen[bytes]
) -> None:
    wait_until(lambda: len(_children(launched)) == 2, 20, "the router and the robot started")
    assert _children(launched) == {"router_cellpc": ROUTER_UID, "robot": ROBOT_UID}
    cell = load_cell_config(cell_file)
    controller = ZenohBus(cell.bus_for(cell.host("cellpc"), "safety"), "usr")
    supervisor = ZenohBus(cell.bus_for(cell.host("cellpc"), "safety"), "usr")
    try:
        assert supervisor.wait_connected(10.0, settle_s=0.3)
        driver: list[SpeedOverride] = []
        # The robot's relay is read-open: anyone of the cell may watch it.
        controller.subscribe(
            controller.key("robot/driver/override"),
            SpeedOverride,
            lambda _k, m: driver.append(m),
        )
        wait_until(lambda: len(driver) > 10, 30, "the robot (its own user) relaying stops")
        stop = threading.Event()

        def publish() -> None:
            i = 0
            while not stop.is_set():
                supervisor.publish(
                    supervisor.key("safety/speed_override"),
                    SpeedOverride(stamp_ns=time.time_ns(), scale=0.5, stop=False, seq=i),
                )
                i += 1
                time.sleep(0.02)

        t = threading.Thread(target=publish)
        t.start()
        try:
            wait_until(
                lambda: any(m.scale == 0.5 and not m.stop for m in driver),
                15,
                "the supervisor's 0.5 applied by the robot",
            )
        finally:
            stop.set()
            t.join()
    finally:
        controller.close()
        supervisor.close()
