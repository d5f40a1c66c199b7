"""`pip install .` without extras gives a working cell: every module of the services and
the commands imports, and `hricell --help` runs, with the extras' packages absent.

The packages of the extras (and of the test tools) are made unimportable in a fresh
interpreter, so a module that needs one at import time fails here as it would for a
user. Together with `deptry` in `make lint` (the declared runtime dependencies are
exactly what the code imports) this stands for a fresh venv, without building one in
every test run.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from ..conftest import REPO_ROOT

#: Distribution -> the modules it provides, for the extras' packages.
MODULES = {
    "filterpy": "filterpy",
    "pyinstrument": "pyinstrument",
    "py-spy": "py_spy",
    "open3d": "open3d",
    "pyrealsense2": "pyrealsense2",
    "pytest": "pytest,_pytest",
    "pytest-timeout": "pytest_timeout",
    "pytest-xdist": "xdist",
    "hypothesis": "hypothesis",
    "ruff": "ruff",
    "mypy": "mypy",
    "import-linter": "importlinter",
    "deptry": "deptry",
    "psutil": "psutil",
    "protobuf": "google.protobuf",
    "ur-rtde": "rtde_receive,rtde_io,rtde_control",
    "rosbags": "rosbags",
    "foxglove-schemas-protobuf": "foxglove_schemas_protobuf",
    "websockets": "websockets",
}

BLOCK_AND_IMPORT = r"""
import importlib, importlib.abc, pkgutil, sys
blocked = set(sys.argv[1].split(","))

class Absent(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name in blocked or any(name.startswith(b + ".") for b in blocked):
            raise ModuleNotFoundError(f"No module named {name!r} (an extra, not installed)")
        return None

sys.meta_path.insert(0, Absent())
import services, tools
failed = []
for pkg in (services, tools):
    for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
        if info.name.endswith("__main__"):
            continue
        try:
            importlib.import_module(info.name)
        except Exception as exc:
            failed.append(f"{info.name}: {type(exc).__name__}: {exc}")
print("\n".join(failed))
sys.exit(1 if failed else 0)
"""


def _extras_modules() -> list[str]:
    project = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]
    names = []
    for reqs in project["optional-dependencies"].values():
        for req in reqs:
            dist = req.split(";")[0].split(">")[0].split("=")[0].split("[")[0].strip()
            if dist == "hricell":
                continue
            assert dist in MODULES, f"pyproject.toml: extra {dist!r} has no module listed here"
            names += MODULES[dist].split(",")
    return sorted(set(names))


def test_every_service_and_command_imports_without_the_extras() -> None:
    blocked = _extras_modules()
    assert "open3d" in blocked and "filterpy" in blocked and "pytest" in blocked
    r = subprocess.run(
        [sys.executable, "-c", BLOCK_AND_IMPORT, ",".join(blocked)],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert r.returncode == 0, r.stdout + r.stderr


def test_the_blocker_would_catch_a_module_that_needs_an_extra() -> None:
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            BLOCK_AND_IMPORT.replace("import services, tools", "import filterpy"),
            "filterpy",
        ],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode != 0 and "an extra, not installed" in r.stderr


def test_hricell_help_and_version_run_without_the_extras() -> None:
    code = BLOCK_AND_IMPORT.split("import services, tools")[0] + (
        "from tools.cli import main\n"
        "for argv in (['--help'], ['--version']):\n"
        "    try:\n"
        "        main(argv)\n"
        "    except SystemExit as e:\n"
        "        assert e.code == 0, (argv, e.code)\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code, ",".join(_extras_modules())],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert "usage: hricell" in r.stdout and "hricell 0." in r.stdout


def test_every_shipped_config_is_package_data() -> None:
    """The wheel carries every file under configs/ (pyproject's package-data globs)."""
    setuptools = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    globs = setuptools["package-data"]["configs"]
    configs = REPO_ROOT / "configs"
    shipped = {p for g in globs for p in configs.glob(g)}
    on_disk = {p for p in configs.rglob("*") if p.is_file() and p.suffix == ".toml"}
    assert on_disk and on_disk <= shipped, sorted(str(p) for p in on_disk - shipped)
    assert "configs*" in setuptools["packages"]["find"]["include"]


def test_the_default_configs_are_found_from_any_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``configs/demo.toml`` names the installed copy where the working directory has none;
    a user's own file of that name wins, and a typo stays a typo."""
    from configs import CONFIGS_DIR, resolve

    argv = ["launch", "--config", "configs/demo.toml", "--host", "all", "--check"]
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", *argv],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"{CONFIGS_DIR / 'demo.toml'}: good" in r.stdout
    monkeypatch.chdir(tmp_path)
    assert resolve("configs/demo.toml") == CONFIGS_DIR / "demo.toml"
    assert resolve("configs/robots/lrmate200ib_opw.toml").is_file()
    assert resolve("configs/demo.tom") == Path("configs/demo.tom")
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "demo.toml").write_text("")
    assert resolve("configs/demo.toml") == Path("configs/demo.toml")
