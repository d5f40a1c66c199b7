"""Cell config: the shipped configs load; every mistake is reported as file:field: problem."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from bus import ConfigError
from configs import CONFIGS_DIR
from services.cellconfig import load_cell_config, router_instance_name
from services.registry import known_kinds

GOOD = """
[cell]
id = "c1"

[[hosts]]
name = "a"
services = ["mon"]

[hosts.router]
listen = ["tcp/127.0.0.1:17000"]

[services.mon]
kind = "health_monitor"
expect = ["x"]
"""


def test_shipped_configs_load(repo_root: Path) -> None:
    for name in ("cell.toml", "demo.toml"):
        cell = load_cell_config(CONFIGS_DIR / name)
        for host in cell.hosts:
            for svc in cell.host_services(host):
                assert cell.service(svc).kind


def test_router_is_implicit_and_first(write_config: Callable[..., Path]) -> None:
    cell = load_cell_config(write_config(GOOD))
    host = cell.host("a")
    assert cell.host_services(host) == (router_instance_name("a"), "mon")
    assert cell.bus_for(host).connect == ("tcp/127.0.0.1:17000",)
    assert cell.service("mon").settings.expect == ("x",)


@pytest.mark.parametrize(
    ("edit", "field", "words"),
    [
        (lambda t: t.replace('id = "c1"', "id = 5"), "cell.id", "Expected `str`"),
        (lambda t: t.replace('id = "c1"', 'id = "C 1"'), "cell", "lower-case"),
        (lambda t: t.replace('[cell]\nid = "c1"', "[cell]"), "cell", "missing required field `id`"),
        (
            lambda t: t + "\n[launcher]\nheartbeat_period_s = -1\n",
            "launcher.heartbeat_period_s",
            "> 0",
        ),
        (
            lambda t: t.replace('kind = "health_monitor"', 'kind = "teleporter"'),
            "services.mon.kind",
            "known kinds: " + ", ".join(known_kinds()),
        ),
        (
            lambda t: t.replace('expect = ["x"]', "expect = 3"),
            "services.mon.expect",
            "Expected `array`",
        ),
        (
            lambda t: t.replace('expect = ["x"]', "expct = []"),
            "services.mon",
            "unknown field `expct`",
        ),
        (
            lambda t: t.replace('services = ["mon"]', 'services = ["nope"]'),
            "hosts[0].services[0]",
            "defined services: mon",
        ),
        (
            lambda t: t.replace("tcp/127.0.0.1:17000", "127.0.0.1:17000"),
            "hosts[0].router",
            "not a zenoh locator",
        ),
        (lambda t: t + '\n[[hosts]]\nname = "a"\n', "hosts[1].name", "listed twice"),
        (lambda t: t + '\n[bus]\nmode = "hub"\n', "bus.mode", "Invalid enum value 'hub'"),
        (
            lambda t: t + '\n[services.mon.restart]\npolicy = "sometimes"\n',
            "services.mon.restart.policy",
            "Invalid enum value",
        ),
        (
            lambda t: t.replace('expect = ["x"]', 'expect = ["x"]\nnice = 25'),
            "services.mon.nice",
            "nice = 25, expected a whole number in 0..19",
        ),
        (
            lambda t: t.replace('expect = ["x"]', 'expect = ["x"]\nnice = "low"'),
            "services.mon.nice",
            "nice = 'low'",
        ),
    ],
)
def test_mistakes_name_file_field_and_problem(
    write_config: Callable[..., Path], edit: Callable[[str], str], field: str, words: str
) -> None:
    path = write_config(edit(GOOD))
    with pytest.raises(ConfigError) as info:
        load_cell_config(path)
    err = info.value
    assert err.file == str(path)
    assert err.field == field, str(err)
    assert words in err.problem, str(err)
    assert str(err).startswith(f"{path}:{field}: ")


def test_missing_and_unparsable_files(tmp_path: Path, write_config: Callable[..., Path]) -> None:
    with pytest.raises(ConfigError, match="file not found"):
        load_cell_config(tmp_path / "absent.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_cell_config(write_config("[cell\nid=1"))


def test_unknown_host_lists_the_hosts(write_config: Callable[..., Path]) -> None:
    cell = load_cell_config(write_config(GOOD))
    with pytest.raises(ConfigError, match="hosts are: a"):
        cell.host("b")


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_the_launcher_starts_a_service_at_its_nice_value(
    write_config: Callable[..., Path],
) -> None:
    import logging
    import os

    from services.launcher.launcher import Launcher

    cell = load_cell_config(
        write_config(GOOD.replace('expect = ["x"]', 'expect = ["x"]\nnice = 7'))
    )
    assert cell.service("mon").nice == 7
    launcher = Launcher(cell, [cell.host("a")], logging.getLogger("t"))
    (child,) = [c for c in launcher.children if c.instance == "mon"]
    child.argv = ["sleep", "10"]  # the process, not the service, is under test
    launcher._spawn(child)
    assert child.proc is not None
    try:
        fields = Path(f"/proc/{child.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        mine = os.getpriority(os.PRIO_PROCESS, 0)
        assert int(fields[16]) == min(19, mine + 7)  # field 19 of stat: nice
    finally:
        child.proc.kill()
        child.proc.wait()


def test_a_service_process_loads_its_own_settings_and_none_of_the_others(
    repo_root: Path,
) -> None:
    import subprocess
    import sys

    demo = CONFIGS_DIR / "demo.toml"
    cell = load_cell_config(demo, only="health_monitor")
    assert cell.service("health_monitor").settings is not None
    assert all(s.settings is None for n, s in cell.services.items() if n != "health_monitor")
    # Every kind and host is still checked, and the full load agrees on them.
    full = load_cell_config(demo)
    assert {n: s.kind for n, s in cell.services.items()} == {
        n: s.kind for n, s in full.services.items()
    }
    assert cell.service("health_monitor").settings == full.service("health_monitor").settings
    # A light service does not import the trackers' libraries to read its config.
    code = (
        "import sys\n"
        "from services.cellconfig import load_cell_config\n"
        f"load_cell_config({str(demo)!r}, only='health_monitor')\n"
        "print(sorted(m for m in ('numba', 'cv2', 'scipy', 'pinocchio') if m in sys.modules))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=repo_root
    )
    assert out.stdout.strip() == "[]", out.stdout


def test_a_mistake_in_another_service_is_still_found_when_loading_one(
    write_config: Callable[..., Path],
) -> None:
    bad = GOOD + '\n[services.other]\nkind = "no_such_kind"\n'
    with pytest.raises(ConfigError, match="unknown service kind"):
        load_cell_config(write_config(bad), only="mon")
