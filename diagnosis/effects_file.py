"""The fitted effects as a TOML snippet the simulator loads (``--write-effects``).

``[robot_effects]`` holds the fields of ``sim.controller.RobotEffects`` (copy it
under ``[services.sim.robot_effects]`` of a cell config, or load it with
:func:`load_effects`); ``[stream_timing]`` holds the joint stream's clock errors
(latency, clock drift), which are not controller effects: the simulator's joint
stream has no delay model yet, so :func:`diagnosis.generate.simulate` applies them.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import msgspec
import numpy as np

from diagnosis.diagnose import Diagnosis
from diagnosis.generate import StreamTiming
from kinematics.transforms import rpy_to_matrix
from sim.controller import ControllerSettings, RobotEffects

__all__ = [
    "apply_effects",
    "camera_effects_toml",
    "effects_toml",
    "fitted_robot_effects",
    "load_effects",
    "write_effects",
    "write_mcap_effects",
]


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
    for effect, field_name in _PER_JOINT:
        if effect in fx:
            a = fx[effect]
            value = _joints_value(0.0, a.x[: len(names)], a.tied)
            lines.append(f"{field_name} = {value}" + ("" if a.tied else f"  # {', '.join(names)}"))
    if "gravity_sag" in fx:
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


#: The effects fitted tied over the joints or per joint, and their RobotEffects fields.
_PER_JOINT = (
    ("servo_lag", "servo_lag_s"),
    ("backlash", "backlash_rad"),
    ("gravity_sag", "gravity_compliance_rad_per_nm"),
)


def _joints_value(base: float | np.ndarray, x: np.ndarray, tied: bool) -> str:
    """A servo lag or backlash as TOML: the configured ``base`` plus the fitted ``x``,
    one number when fitted tied over the joints, else a list, one per joint."""
    total = np.asarray(base, dtype=float) + np.asarray(x, dtype=float)
    if tied and np.ndim(base) == 0:
        return f"{float(total.flat[0]):.9g}"
    values = np.broadcast_to(total, np.shape(x))
    return "[" + ", ".join(f"{float(v):.9g}" for v in values) + "]"


def camera_effects_toml(diag: object) -> list[str]:
    """``[cameras.<name>]`` sections of the fitted camera effects of an MCAP diagnosis
    (absolute values: the configured ones where nothing was fitted)."""
    from diagnosis.camera_model import PARAMS
    from diagnosis.mcap_mode import McapDiagnosis

    assert isinstance(diag, McapDiagnosis)
    lines: list[str] = []
    for cam, cd in diag.cameras.items():
        fitted = cd.final.effects
        if not fitted:
            continue
        x = dict(zip(PARAMS, (float(v) for v in cd.final.x), strict=True))
        spec = cd.data.view.spec
        lines += ["", f"[cameras.{cam}]", f"# {', '.join(fitted)}"]
        if "depth_scale_bias" in fitted:
            lines.append(f"scale = {x['scale']:.9g}")
        if "depth_offset" in fitted:
            lines.append(f"offset_m = {x['offset_m']:.9g}")
        if "depth_noise_quadratic" in fitted:
            lines += ["noise = true", f"noise_coeff_per_m = {x['noise_coeff_per_m']:.9g}"]
        if "depth_dropout" in fitted:
            if x["range_max_m"] < 1e3 or x["range_min_m"] > 0:
                lines += [
                    "range_limits = true",
                    f"range_min_m = {x['range_min_m']:.9g}",
                    f"range_max_m = {min(x['range_max_m'], 1e3):.9g}",
                ]
            if x["max_incidence_deg"] < 90.0:
                lines += [
                    "grazing_dropout = true",
                    f"max_incidence_deg = {x['max_incidence_deg']:.9g}",
                ]
        if "lens_distortion" in fitted:
            d = (x["k1"], x["k2"], *spec.depth.dist[2:])
            lines.append("dist = [" + ", ".join(f"{v:.9g}" for v in d) + "]")
        if "extrinsic_offset" in fitted:
            import pinocchio as pin

            delta = np.eye(4)
            delta[:3, :3] = rpy_to_matrix(x["rx_rad"], x["ry_rad"], x["rz_rad"])
            delta[:3, 3] = [x["tx_m"], x["ty_m"], x["tz_m"]]
            e0 = spec.extrinsic_offset
            full = (np.asarray(e0.matrix()) if e0 is not None else np.eye(4)) @ delta
            rpy = pin.rpy.matrixToRpy(full[:3, :3])
            lines.append(
                "extrinsic_offset = {xyz_m = ["
                + ", ".join(f"{v:.9g}" for v in full[:3, 3])
                + "], rpy_rad = ["
                + ", ".join(f"{float(v):.9g}" for v in rpy)
                + "]}"
            )
    return lines


def _robot_lines(diag: object) -> list[str]:
    """``[robot_effects]`` of an MCAP diagnosis: the configured value plus the fitted
    one (the joint fits are on top of the configured simulator), only the fields fitted."""
    from diagnosis.mcap_mode import McapDiagnosis

    assert isinstance(diag, McapDiagnosis) and diag.settings is not None
    conf = diag.settings.robot_effects
    fx: dict[str, object] = {}
    tied_of: dict[str, bool] = {}
    for key in ("robot/joint_state", "sim/truth/joint_state"):
        d = diag.joints.get(key)
        if d is not None:
            for a in d.final.effects:
                fx.setdefault(a.name, a.x)
                tied_of.setdefault(a.name, a.tied)
    lines = ["[robot_effects]"]
    for effect, field_name in _PER_JOINT:
        if effect in fx:
            x = np.asarray(fx[effect], dtype=float)
            tied = tied_of.get(effect, True)
            value = getattr(conf, field_name)
            configured = (
                conf.per_joint(field_name, len(x)) if isinstance(value, tuple) else float(value)
            )
            lines.append(f"{field_name} = {_joints_value(configured, x, tied)}")
    if "joint_offset" in fx:
        v = list(fx["joint_offset"])  # type: ignore[call-overload]
        base = list(conf.joint_offset_rad) or [0.0] * len(v)
        lines.append(
            "joint_offset_rad = ["
            + ", ".join(f"{b + float(x):.9g}" for b, x in zip(base, v, strict=False))
            + "]"
        )
    lines += _torque_lines(diag, conf)
    timing = [n for n in ("latency", "clock_drift") if n in fx]
    if timing:
        lines.append(
            f"# also found on the joint stream (not simulator effects): {', '.join(timing)}"
        )
    return lines if len(lines) > 1 else []


#: Torque terms of diagnosis.torque and the RobotEffects fields they set.
_TORQUE_FIELDS = {
    "torque_scale": "torque_scale",
    "torque_offset": "torque_offset_nm",
    "coulomb_friction": "coulomb_friction_nm",
    "viscous_friction": "viscous_friction_nm_s_per_rad",
}


def _torque_lines(diag: object, conf: RobotEffects) -> list[str]:
    """The torque terms found on ``robot/joint_state.effort_nm``, composed with the
    configured ones: the reading ``s (s_c tau + f_c + o_c) + f + o`` is the simulator's
    with gain ``s s_c``, friction ``s f_c + f`` and zero ``s o_c + o``."""
    from diagnosis.mcap_mode import McapDiagnosis

    assert isinstance(diag, McapDiagnosis)
    stream = diag.report.get("streams", {}).get("robot/joint_state", {})  # type: ignore[attr-defined]
    torques = stream.get("torques") if isinstance(stream, dict) else None
    if not isinstance(torques, dict) or not any(c["terms"] for c in torques["channels"]):
        return []
    channels = torques["channels"]
    n = len(channels)
    zeros = [0.0] * n
    s_c = np.asarray(conf.torque_scale or [1.0] * n, dtype=float)
    s = np.array([c["terms"].get("torque_scale", {"value": 1.0})["value"] for c in channels])

    def found(term: str) -> np.ndarray:
        return np.array([c["terms"].get(term, {"value": 0.0})["value"] for c in channels])

    values = {
        "torque_scale": s * s_c,
        "torque_offset_nm": s * np.asarray(conf.torque_offset_nm or zeros) + found("torque_offset"),
        "coulomb_friction_nm": s * np.asarray(conf.coulomb_friction_nm or zeros)
        + found("coulomb_friction"),
        "viscous_friction_nm_s_per_rad": s * np.asarray(conf.viscous_friction_nm_s_per_rad or zeros)
        + found("viscous_friction"),
    }
    used = {_TORQUE_FIELDS[t] for c in channels for t in c["terms"]} | {
        f for f in values if getattr(conf, f)
    }
    return [
        f"{f} = [" + ", ".join(f"{v:.9g}" for v in values[f]) + "]" for f in values if f in used
    ]


def fitted_robot_effects(diag: object) -> RobotEffects | None:
    """The cell's robot effects with the joint streams' findings applied (the
    ``[robot_effects]`` :func:`write_mcap_effects` writes), or None if nothing was
    found that the simulator models."""
    lines = _robot_lines(diag)
    if not lines:
        return None
    from diagnosis.mcap_mode import McapDiagnosis

    assert isinstance(diag, McapDiagnosis) and diag.settings is not None
    found = tomllib.loads("\n".join(lines))["robot_effects"]
    merged = msgspec.to_builtins(diag.settings.robot_effects) | found
    return msgspec.convert(merged, RobotEffects)


def _controller_lines(diag: object) -> list[str]:
    """``[controller]``: the reaction and braking of a fitted ``braking_delay``."""
    from diagnosis.mcap_mode import McapDiagnosis

    assert isinstance(diag, McapDiagnosis) and diag.settings is not None
    found = any(f["effect"] == "braking_delay" for f in diag.report["findings"])  # type: ignore[attr-defined]
    b = diag.braking
    if not found or b is None:
        return []
    c = diag.settings.controller
    return [
        "",
        "[controller]",
        "# braking_delay: the robot reacts later and brakes more gently than configured",
        f"reaction_s = {c.reaction_s + b.delay_s:.9g}",
        f"brake_decel_factor = {c.brake_decel_factor * b.ratio:.9g}",
    ]


def write_mcap_effects(diag: object, path: Path, source: str = "") -> None:
    """The effects fitted in an MCAP diagnosis as a snippet :func:`apply_effects`
    loads onto the cell's ``[services.sim]``: ``[robot_effects]`` (fields fitted on
    the joint streams) and ``[cameras.<name>]`` (the fields of
    ``sim.depth_effects.DepthEffects``, the depth intrinsics' ``dist`` and the
    camera's ``extrinsic_offset``)."""
    text = [
        f"# Fitted by hricell diagnose{f' from {source}' if source else ''}.",
        "# Absolute values (the configured ones plus what was fitted); load onto the cell's",
        "# [services.sim] with diagnosis.effects_file.apply_effects.",
    ]
    text += _robot_lines(diag)
    text += _controller_lines(diag)
    text += camera_effects_toml(diag)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(text) + "\n")


def apply_effects(settings: object, path: Path) -> object:
    """``settings`` (a :class:`sim.scene.SimSettings`) with the effects of the snippet
    at ``path`` switched on: ``[robot_effects]`` replaces the robot's effects and
    ``[controller]`` the controller's reaction and braking, ``[cameras.<name>]``
    that camera's depth effects, lens and pose error."""
    from kinematics.robot_config import Placement
    from sim.depth_effects import DepthEffects
    from sim.scene import SimSettings

    assert isinstance(settings, SimSettings)
    with path.open("rb") as f:
        doc = tomllib.load(f)
    out = settings
    if doc.get("robot_effects"):
        merged = msgspec.to_builtins(out.robot_effects) | doc["robot_effects"]
        out = msgspec.structs.replace(out, robot_effects=msgspec.convert(merged, RobotEffects))
    if doc.get("controller"):
        merged = msgspec.to_builtins(out.controller) | doc["controller"]
        out = msgspec.structs.replace(out, controller=msgspec.convert(merged, ControllerSettings))
    cams = []
    for c in out.cameras:
        sec = dict(doc.get("cameras", {}).get(c.name, {}))
        if not sec:
            cams.append(c)
            continue
        dist = sec.pop("dist", None)
        extr = sec.pop("extrinsic_offset", None)
        eff = msgspec.to_builtins(c.depth_effects()) | sec
        c = msgspec.structs.replace(c, effects=msgspec.convert(eff, DepthEffects))
        if dist is not None:
            c = msgspec.structs.replace(c, depth=msgspec.structs.replace(c.depth, dist=tuple(dist)))
        if extr is not None:
            c = msgspec.structs.replace(c, extrinsic_offset=msgspec.convert(extr, Placement))
        cams.append(c)
    return msgspec.structs.replace(out, cameras=tuple(cams))
