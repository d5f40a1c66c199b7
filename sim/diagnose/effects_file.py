"""The fitted effects as a TOML snippet the simulator loads (``--write-effects``).

``[robot_effects]`` holds the fields of ``sim.controller.RobotEffects`` (copy it
under ``[services.sim.robot_effects]`` of a cell config, or load it with
:func:`load_effects`); ``[stream_timing]`` holds the joint stream's clock errors
(latency, clock drift), which are not controller effects: the simulator's joint
stream has no delay model yet, so :func:`sim.diagnose.generate.simulate` applies them.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import msgspec

from sim.controller import RobotEffects
from sim.diagnose.diagnose import Diagnosis
from sim.diagnose.generate import StreamTiming

__all__ = ["effects_toml", "load_effects", "write_effects"]


def effects_toml(diag: Diagnosis, source: str = "") -> str:
    """The snippet for every effect in the final model (ambiguous ones included, with
    a comment: the fit that scored best of the indistinguishable ones)."""
    fx = {a.name: a for a in diag.final.effects}
    ambiguous = {s.chosen for s in diag.steps if s.ambiguous_with}
    names = diag.channels
    lines = [
        f"# Fitted by hricell diagnose{f' from {source}' if source else ''}.",
        "# [robot_effects] loads as sim.controller.RobotEffects"
        " ([services.sim.robot_effects] in a cell config).",
    ]
    for name in sorted(ambiguous):
        lines.append(f"# {name}: ambiguous on this data (see diagnosis.json), best fit written")
    for a in diag.final.effects:
        if a.window is not None:
            lines.append(
                f"# {a.name}: present only in {a.window[0]:.3f}-{a.window[1]:.3f} s of the "
                "recording; written for the whole run"
            )
    lines.append("[robot_effects]")
    if "servo_lag" in fx:
        lines.append(f"servo_lag_s = {float(fx['servo_lag'].x[0]):.9g}")
    if "backlash" in fx:
        lines.append(f"backlash_rad = {float(fx['backlash'].x[0]):.9g}")
    if "gravity_sag" in fx:
        lines.append(f"gravity_compliance_rad_per_nm = {float(fx['gravity_sag'].x[0]):.9g}")
        joints = [j + 1 for j in diag.data.ctx.sag_joints]
        lines.append(f"gravity_sag_joints = [{', '.join(map(str, joints))}]")
    if "joint_offset" in fx:
        vals = ", ".join(f"{float(v):.9g}" for v in fx["joint_offset"].x[: len(names)])
        lines.append(f"joint_offset_rad = [{vals}]  # {', '.join(names)}")
    lines += [
        "",
        "# The joint stream's clock against the expected one (not controller effects).",
        "[stream_timing]",
        f"latency_s = {float(fx['latency'].x[0]) if 'latency' in fx else 0.0:.9g}",
        f"clock_drift_ppm = {float(fx['clock_drift'].x[0]) if 'clock_drift' in fx else 0.0:.9g}",
    ]
    return "\n".join(lines) + "\n"


def write_effects(diag: Diagnosis, path: Path, source: str = "") -> None:
    """Write :func:`effects_toml` to ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(effects_toml(diag, source))


def load_effects(path: Path) -> tuple[RobotEffects, StreamTiming]:
    """Read a snippet back: the controller's effects and the stream timing."""
    with path.open("rb") as f:
        doc = tomllib.load(f)
    effects = msgspec.convert(doc.get("robot_effects", {}), RobotEffects)
    timing = StreamTiming(**doc.get("stream_timing", {}))
    return effects, timing
