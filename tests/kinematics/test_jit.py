"""The kernel switch (kinematics.jit): interpreted processes never load numba and get
the compiled kernels' answers; the mode cannot change under kernels already compiled;
the launcher starts the interpreted kinds interpreted."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from services.cellconfig import load_cell_config
from services.launcher import Launcher
from services.registry import KINDS
from tests.cells import cell_toml

REPO_ROOT = Path(__file__).resolve().parents[2]

_IK = """
import json, sys
import numpy as np
{prelude}
from configs import CONFIGS_DIR
from kinematics import ArmModel, ClosedFormIK, load_robot_config
import services.event_handler.node, services.ar_overlay.node  # the interpreted kinds' nodes
cfg = load_robot_config(CONFIGS_DIR / "robots" / "lrmate200ib_opw.toml")
q = np.array([0.3, -0.4, 0.2, 0.5, -0.6, 0.7])
pose = ArmModel.from_config(cfg).fk(q)
sols = ClosedFormIK(cfg).solve(pose, q)
print(json.dumps({{"numba": "numba" in sys.modules, "llvmlite": "llvmlite" in sys.modules,
                  "q": [s.q.tolist() for s in sols]}}))
"""


def _run(prelude: str) -> dict[str, object]:
    out = subprocess.run(
        [sys.executable, "-c", _IK.format(prelude=prelude)],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def test_an_interpreted_process_loads_no_numba_and_solves_as_the_compiled_one() -> None:
    interpreted = _run("from kinematics.jit import interpret_kernels; interpret_kernels()")
    compiled = _run("")
    assert interpreted["numba"] is False and interpreted["llvmlite"] is False
    assert compiled["numba"] is True  # the same script does load it when compiled
    q_i, q_c = np.array(interpreted["q"]), np.array(compiled["q"])
    assert q_i.shape == q_c.shape and q_i.shape[0] >= 1
    np.testing.assert_allclose(q_i, q_c, atol=1e-12)


def test_the_mode_cannot_change_once_a_kernel_is_compiled() -> None:
    script = (
        "import kinematics.ik_closed_form\n"
        "from kinematics.jit import KernelModeError, interpret_kernels, kernels_interpreted\n"
        "try:\n"
        "    interpret_kernels()\n"
        "except KernelModeError as e:\n"
        "    print(len(e.defined), kernels_interpreted(), e)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script], cwd=REPO_ROOT, capture_output=True, text=True,
        timeout=300, check=True,
    )  # fmt: skip
    n, interpreted, message = out.stdout.strip().split(" ", 2)
    assert int(n) >= 1 and interpreted == "False"
    assert "kinematics.ik_closed_form._wrap" in message
    assert "before importing any kernel module" in message


def test_the_launcher_starts_exactly_the_interpreted_kinds_interpreted(
    write_config: Callable[..., Path],
) -> None:
    services = {
        "mon": 'kind = "health_monitor"\nexpect = ["events"]',
        "events": 'kind = "event_handler"',
    }
    cell = load_cell_config(write_config(cell_toml("jit", "tcp/127.0.0.1:7999", services)))
    launcher = Launcher(cell, [cell.host("a")], logging.getLogger("t"))
    flagged = {c.kind: "--interpreted-kernels" in c.argv for c in launcher.children}
    assert flagged == {k: not KINDS[k].compiled for k in flagged}
    assert flagged["event_handler"] and not flagged["health_monitor"]
    assert KINDS["safety_supervisor"].compiled  # its cycle runs compiled
