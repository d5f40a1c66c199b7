"""``hricell diagnose RECORDING.mcap --config CELL.toml``: every channel of a
recording against the configured simulator (see docs/diagnose.md).

Joint channels (``robot/joint_state``, and ``sim/truth/joint_state`` when the
recording has it) go through the joint diagnosis (``diagnose.py``) with the
re-simulated streams as the expected ones; each camera's depth through the camera
diagnosis (``camera_diagnose.py``); marker points, the tracked tool and skeleton
joints are located (``point_channels.py``). With ``expected`` (another recording)
the joint, marker, tool and skeleton channels come from it instead of a
re-simulation (aligned on the robot's task transitions); the cameras are still
modelled from the config.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from diagnosis.braking import ACCEPT as BRAKING_ACCEPT
from diagnosis.braking import BrakingFit, braking_settings, fit_braking
from diagnosis.camera_diagnose import CameraDiagnosis
from diagnosis.diagnose import Diagnosis, diagnose_arrays
from diagnosis.generate import gravity_function
from diagnosis.mcap_cameras import diagnose_cameras
from diagnosis.mcap_torques import torque_diagnosis, torque_findings
from diagnosis.point_channels import locate_points
from diagnosis.recording import PointSeries, RecordedStreams, Series, read_recording
from diagnosis.resim import Origin, Resim, find_origin, resimulate
from diagnosis.unexplained import verdict
from kinematics import ArmModel, load_robot_config
from sim.scene import SimSettings

__all__ = ["McapDiagnosis", "diagnose_recording"]

Array = NDArray[np.float64]
# rad: the least noise floor of a joint channel. A simulator's encoders have none;
# 20 urad is about one count of an 18-bit encoder, and the size of the
# re-simulation's own error where the simulator stepped between two joint states
# (for a camera frame) and the expected stream is read linearly across that step.
MIN_JOINT_SIGMA = 2e-5


@dataclass
class McapDiagnosis:
    """The diagnosis of a recording."""

    report: dict[str, object]
    joints: dict[str, Diagnosis] = field(default_factory=dict)
    cameras: dict[str, CameraDiagnosis] = field(default_factory=dict)
    settings: SimSettings | None = None
    seconds: float = 0.0
    minutes: float = 0.0
    warnings: list[str] = field(default_factory=list)
    timing: dict[str, float] = field(default_factory=dict)
    braking: BrakingFit | None = None
    joints_measured: Series | None = None


def _interp_points(t_src: NDArray[np.int64], pts: Array, t_dst: NDArray[np.int64]) -> Array:
    out = np.full((len(t_dst), pts.shape[1], 3), np.nan)
    if len(t_src) < 2:
        return out
    ts, td = (t_src - t_src[0]) / 1e9, (t_dst - t_src[0]) / 1e9
    inside = (td >= ts[0]) & (td <= ts[-1])
    for j in range(pts.shape[1]):
        for c in range(3):
            col = pts[:, j, c]
            ok = np.isfinite(col)
            if ok.sum() >= 2:
                out[inside, j, c] = np.interp(td[inside], ts[ok], col[ok])
    return out


def _joint_diagnosis(exp: Series, meas: Series, gravity: object, key: str) -> Diagnosis | None:
    common = [n for n in meas.names if n in exp.names]
    if len(common) != len(meas.names) or len(meas) < 50 or len(exp) < 50:
        return None
    e = exp.values[:, [exp.names.index(n) for n in common]]
    t0 = int(exp.t_ns[0])
    names = [f"q{i + 1}_rad" for i in range(len(common))]
    return diagnose_arrays(
        (exp.t_ns - t0) / 1e9,
        e,
        (meas.t_ns - t0) / 1e9,
        meas.values,
        names,
        gravity,  # type: ignore[arg-type]
        [],
        MIN_JOINT_SIGMA,
        "linear",  # the simulator's controller is linear between its steps
    )


def _braking_finding(b: BrakingFit, joints: Series | None) -> dict[str, object]:
    names = [f"robot/joint_state:q{i + 1}_rad" for i in range(len(joints.names if joints else []))]
    return {
        "effect": "braking_delay",
        "stream": "robot/joint_state",
        "channels": names,
        "where": {"time_windows": [list(w) for w in b.windows_s], "region": "protective stops"},
        "parameters": {"braking_delay_s": b.delay_s, "brake_decel_ratio": b.ratio},
        "parameter_ci": {k: list(v) for k, v in b.ci.items()},
        "rms_before": b.rms_before,
        "rms_after": b.rms_after,
        "heldout_rms_before": b.heldout_rms_before,
        "heldout_rms_after": b.heldout_rms_after,
        "noise_floor_rms": b.noise_floor_rms,
        "evidence": f"held-out chi^2 of the stop windows {b.chi2_held_before:.4g} -> "
        f"{b.chi2_held_after:.4g} (2 parameters, {len(b.windows_s)} stops), the robot "
        "re-simulated with the fitted reaction and braking",
    }


def _label(d: dict[str, object], stream: str) -> dict[str, object]:
    out = dict(d)
    out["channels"] = [f"{stream}:{c}" for c in d.get("channels", [])]  # type: ignore[attr-defined]
    out["stream"] = stream
    return out


def _expected_from(
    exp: RecordedStreams, shift_ns: int
) -> tuple[Series | None, Series | None, PointSeries | None, Series | None, PointSeries | None]:
    def sh(s: Series | None) -> Series | None:
        return None if s is None else Series(s.t_ns + shift_ns, s.names, s.values, s.effort_nm)

    def shp(s: PointSeries | None) -> PointSeries | None:
        return None if s is None else PointSeries(s.t_ns + shift_ns, s.names, s.points)

    return (
        sh(exp.joints),
        sh(exp.truth_joints),
        shp(exp.markers),
        sh(exp.tool),
        shp(exp.truth_skeletons or exp.skeletons),
    )


def _align_recordings(
    exp: RecordedStreams, meas: RecordedStreams, period_ns: int
) -> tuple[int, str]:
    """The shift that maps the expected recording's clock onto the measured one."""
    from collections import Counter

    def tr(items: list[tuple[int, str]]) -> list[tuple[int, str, str]]:
        return [
            (items[i][0], items[i - 1][1], items[i][1])
            for i in range(1, len(items))
            if items[i][1] != items[i - 1][1]
        ]

    a = tr([(t, m.task) for t, m in exp.status])
    b = tr([(t, m.task) for t, m in meas.status])
    votes: Counter[int] = Counter()
    for tb, x1, y1 in b:
        for ta, x2, y2 in a:
            if (x1, y1) == (x2, y2):
                votes[round((tb - ta) / period_ns) * period_ns] += 1
    if votes:
        shift, n = votes.most_common(1)[0]
        return int(shift), f"robot/status task transitions ({n} agree)"
    s0 = meas.span_ns[0] - exp.span_ns[0]
    return int(s0), "first joint states (no task transitions to align on)"


def diagnose_recording(
    recording: Path,
    settings: SimSettings | None,
    config_dir: Path | None,
    expected: Path | None = None,
    max_frames: int = 24,
    robot: Path | None = None,
    camera_candidates: list[str] | None = None,
) -> McapDiagnosis:
    """Diagnose ``recording`` against the configured simulator ``settings`` (or the
    ``expected`` recording for the non-camera channels). ``robot`` (a robot config)
    is the arm model instead of the cell's: its inverse dynamics is the model of the
    measured joint torques (``effort_nm``) when the expected stream has none.
    ``camera_candidates`` limits the camera effects tried (all if None)."""
    t_start = time.perf_counter()
    timing: dict[str, float] = {}
    rec = read_recording(recording, max_frames)
    timing["read_s"] = time.perf_counter() - t_start
    warnings = list(rec.warnings)
    if settings is None and expected is None:
        raise ValueError("the MCAP mode needs --config CELL.toml or --expected OTHER.mcap")
    start, end = rec.span_ns
    arm = None
    if robot is not None:
        arm = ArmModel.from_config(load_robot_config(robot))
    elif settings is not None and config_dir is not None:
        arm = ArmModel.from_config(load_robot_config(config_dir / settings.robot))
    gravity = gravity_function(arm) if arm is not None else None
    probes = sorted(
        {
            int(t)
            for s in (rec.markers, rec.tool, rec.skeletons, rec.truth_skeletons)
            if s is not None
            for t in s.t_ns
        }
    )
    frames = sorted({t for f in rec.depth.values() for t in f.stamps_ns})
    origin_info: dict[str, object]
    resim: Resim | None = None
    resim_settings, resim_start = settings, start  # what the re-simulation ran with
    braking: BrakingFit | None = None
    braking_finding: dict[str, object] | None = None
    exp_js: Series | None
    exp_truth: Series | None
    if expected is None:
        assert settings is not None and config_dir is not None
        # most recordings start with the simulation: re-simulate from there, and
        # search for the start only if the robot's tasks disagree
        resim = resimulate(settings, config_dir, rec, start, end, probes, frames)
        origin: Origin = find_origin(settings, config_dir, rec, first=resim)
        if origin.method.startswith("first joint state (no"):
            warnings.append(
                f"{recording}: no robot/status; the re-simulation starts at the first joint state"
            )
        elif origin.agreement < 0.9:
            warnings.append(
                f"{recording}: the re-simulated robot tasks match only "
                f"{origin.agreement:.0%} of the recorded robot/status (different commands, "
                "or not this cell's recording?)"
            )
        if origin.start_ns != start:
            resim = resimulate(settings, config_dir, rec, origin.start_ns, end, probes, frames)
        braking = fit_braking(settings, config_dir, rec, origin.start_ns, end, resim.joints)
        if braking is not None and braking.gain > BRAKING_ACCEPT and braking.distinct:
            # the other effects are fitted on top of the robot that brakes as found
            fitted = braking_settings(settings, braking.delay_s, braking.ratio)
            resim = resimulate(fitted, config_dir, rec, origin.start_ns, end, probes, frames)
            braking_finding = _braking_finding(braking, rec.joints)
        exp_js, exp_truth = resim.joints, resim.truth_joints
        resim_settings = fitted if braking_finding is not None else settings
        resim_start = origin.start_ns
        origin_info = {
            "start_ns": origin.start_ns,
            "method": origin.method,
            "status_agreement": origin.agreement,
        }
        link_t, link_q = resim.probe_t_ns, resim.probe_link
        exp_markers = exp_tool = exp_skel = None
    else:
        exp_rec = read_recording(expected, 1)
        warnings += exp_rec.warnings
        period = int(1e9 / (settings.joint_state_rate_hz if settings else 125.0))
        shift, how = _align_recordings(exp_rec, rec, period)
        exp_js, exp_truth, exp_markers, exp_tool, exp_skel = _expected_from(exp_rec, shift)
        origin_info = {"shift_ns": shift, "method": how, "expected": str(expected)}
        link_t, link_q = np.zeros(0, dtype=np.int64), np.zeros((0, 0))
    timing["expected_s"] = time.perf_counter() - t_start - timing["read_s"]
    t_mark = time.perf_counter()
    report: dict[str, object] = {
        "recording": str(recording),
        "cell": rec.cell,
        "origin": origin_info,
    }
    out = McapDiagnosis(report, settings=settings, braking=braking, joints_measured=rec.joints)
    findings: list[dict[str, object]] = [] if braking_finding is None else [braking_finding]
    ambiguous: list[dict[str, object]] = []
    unexplained: list[dict[str, object]] = []
    streams: dict[str, object] = {}
    # One BLAS thread: the fits multiply tall, thin matrices (thousands of residuals x a
    # few parameters), where BLAS threads cost more than they save on a loaded machine.
    with threadpool_limits(limits=1, user_api="blas"):
        for key, exp_s, meas_s in (
            ("robot/joint_state", exp_js, rec.joints),
            ("sim/truth/joint_state", exp_truth, rec.truth_joints),
        ):
            if exp_s is None or meas_s is None:
                continue
            d = _joint_diagnosis(exp_s, meas_s, gravity, key)
            if d is None:
                warnings.append(
                    f"{recording}:{key}: too few samples or other joints than expected; "
                    "not diagnosed"
                )
                continue
            out.joints[key] = d
            findings += [_label(f, key) for f in d.report["findings"]]  # type: ignore[attr-defined]
            ambiguous += [_label(a, key) for a in d.report["ambiguous"]]  # type: ignore[attr-defined]
            unexplained += [dict(u, stream=key) for u in d.report["unexplained"]]  # type: ignore[attr-defined]
            streams[key] = {
                k: v
                for k, v in d.report.items()
                if k not in ("findings", "ambiguous", "unexplained")
            }
        if rec.joints is not None and rec.joints.effort_nm is not None:
            exp_tau = exp_js
            if resim is not None and resim_settings is not None and config_dir is not None:
                # The torques follow the motion: compare them with a simulator whose arm
                # moves as the joint findings say (servo lag, backlash, sag), so a
                # motion effect is not taken for a torque one.
                from diagnosis.effects_file import fitted_robot_effects

                fx = fitted_robot_effects(out)
                if fx is not None:
                    moved = msgspec.structs.replace(resim_settings, robot_effects=fx)
                    exp_tau = resimulate(moved, config_dir, rec, resim_start, end, [], []).joints
            tr = torque_diagnosis(rec.joints, exp_tau, arm, start)
            if tr.report is None:
                warnings.append(f"{recording}:robot/joint_state.effort_nm: {tr.warning}")
            else:
                stream = streams.setdefault("robot/joint_state", {})
                stream["torques"] = tr.report  # type: ignore[index]
                findings += torque_findings(tr)
                unexplained += [dict(u, stream="robot/joint_state") for u in tr.unexplained]

    # marker points, tool, skeletons
    def fk_points(kind: str) -> Array | None:
        if arm is None or not len(link_t):
            return None
        if kind == "markers":
            m = arm.config.markers
            if m is None:
                return None
            local = np.array([m.p1_m, m.p2_m, m.p3_m])
            return np.array([(arm.fk(q)[:3, :3] @ local.T).T + arm.fk(q)[:3, 3] for q in link_q])
        return np.array([arm.fk(q)[:3, 3] for q in link_q])[:, None, :]

    for key, meas_p, exp_p, kind in (
        ("sim/truth/markers", rec.markers, exp_markers, "markers"),
        (
            "tracking/arm",
            None
            if rec.tool is None
            else PointSeries(rec.tool.t_ns, ["tool"], rec.tool.values[:, None, :]),
            None
            if exp_tool is None
            else PointSeries(exp_tool.t_ns, ["tool"], exp_tool.values[:, None, :]),
            "tool",
        ),
    ):
        if meas_p is None:
            continue
        if exp_p is not None:
            e = _interp_points(exp_p.t_ns, exp_p.points, meas_p.t_ns)
        else:
            pts = fk_points(kind)
            if pts is None:
                continue
            e = _interp_points(link_t, pts, meas_p.t_ns)
        names = meas_p.names if kind == "markers" else ["tool"]
        streams[key] = locate_points(
            (meas_p.t_ns - start) / 1e9,
            names,
            meas_p.points,
            e,
            noise_free=key.startswith("sim/truth/"),
        )
    skel_meas = rec.skeletons or rec.truth_skeletons
    skel_key = "human/skeletons" if rec.skeletons is not None else "sim/truth/skeletons"
    skel_exp = exp_skel if expected is not None else (resim.probe_skeletons if resim else None)
    if skel_meas is not None and skel_exp is not None:
        names = [n for n in skel_meas.names if n in skel_exp.names]
        if names:
            mi = [skel_meas.names.index(n) for n in names]
            ei = [skel_exp.names.index(n) for n in names]
            e = _interp_points(skel_exp.t_ns, skel_exp.points[:, ei], skel_meas.t_ns)
            truth = skel_key.startswith("sim/truth/")
            streams[skel_key] = locate_points(
                (skel_meas.t_ns - start) / 1e9,
                names,
                skel_meas.points[:, mi],
                e,
                1e-5 if truth else 1e-3,
                noise_free=truth,
            )
    timing["joints_and_points_s"] = time.perf_counter() - t_mark
    t_mark = time.perf_counter()
    # cameras
    if settings is not None:
        cams = diagnose_cameras(
            str(recording), settings, rec, resim.moving if resim is not None else {}, start,
            camera_candidates,
        )  # fmt: skip
        out.cameras.update(cams.cameras)
        findings += cams.findings
        ambiguous += cams.ambiguous
        unexplained += cams.unexplained
        streams.update(cams.streams)
        warnings += cams.warnings
    timing["cameras_s"] = time.perf_counter() - t_mark
    minutes = max((end - start) / 1e9, 1e-9) / 60.0
    out.seconds = time.perf_counter() - t_start
    out.timing = timing
    out.minutes = minutes
    report |= {
        "verdict": verdict(findings, ambiguous, unexplained),
        "findings": findings,
        "ambiguous": ambiguous,
        "unexplained": unexplained,
        "streams": streams,
        "duration_s": (end - start) / 1e9,
        "seconds": out.seconds,
        "seconds_by_part": timing,
        "warnings": warnings,
    }
    out.report = report
    out.warnings = warnings
    return out
