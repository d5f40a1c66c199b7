"""The report of the MCAP mode: ``diagnosis.json``, ``diagnosis.html`` with the
before/after plots of every finding against the variable that exposes it (depth
for a depth bias or noise, image radius for lens distortion, image column for a
pose error, depth for dropout; the joint findings as in the table mode), and one
console line per finding."""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from diagnosis.camera_diagnose import CameraDiagnosis
from diagnosis.camera_effects import CAMERA_EFFECTS, evaluate
from diagnosis.channels import unit_of
from diagnosis.mcap_mode import McapDiagnosis
from diagnosis.plots import scatter_svg
from diagnosis.report import _plot as joint_plot
from diagnosis.report import summary_lines as joint_lines
from diagnosis.report import torque_lines, write_report_files

__all__ = ["camera_line", "mcap_summary", "write_mcap_report"]

Array = NDArray[np.float64]


def _ci(f: dict[str, object], p: str, fmt: object) -> str:
    lo, hi = f["parameter_ci"][p]  # type: ignore[index]
    assert callable(fmt)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return ""
    return f" (95% CI {fmt(lo)} - {fmt(hi)})"


def camera_line(f: dict[str, object]) -> str:
    """A camera finding in words."""
    name = str(f["effect"])
    cam = str(f["channels"][0]).split("/")[1]  # type: ignore[index]
    p: dict[str, float] = f["parameters"]  # type: ignore[assignment]
    conf: dict[str, float] = f.get("configured", {})  # type: ignore[assignment]
    if name == "depth_scale_bias":
        pct = lambda v: f"{abs(v - 1) * 100:.3g}%"  # noqa: E731
        what = (
            f"depth reads {pct(p['scale'])} {'long' if p['scale'] > 1 else 'short'} on {cam}"
            + _ci(f, "scale", lambda v: f"{(v - 1) * 100:.3g}%")
        )
    elif name == "depth_offset":
        what = (
            f"depth reads {abs(p['offset_m']) * 1e3:.3g} mm "
            f"{'long' if p['offset_m'] > 0 else 'short'} on {cam}"
            + _ci(f, "offset_m", lambda v: f"{v * 1e3:.3g} mm")
        )
    elif name == "lens_distortion":
        what = (
            f"lens distortion on {cam}: k1 {p['k1']:.4g}"
            + _ci(f, "k1", lambda v: f"{v:.4g}")
            + f", k2 {p['k2']:.4g}"
            + _ci(f, "k2", lambda v: f"{v:.4g}")
        )
    elif name == "extrinsic_offset":
        rot = math.degrees(math.sqrt(sum(p[k] ** 2 for k in ("rx_rad", "ry_rad", "rz_rad"))))
        tr = 1e3 * math.sqrt(sum(p[k] ** 2 for k in ("tx_m", "ty_m", "tz_m")))
        what = (
            f"{cam} sits {rot:.3g} deg and {tr:.3g} mm from its calibration (rpy "
            + ", ".join(f"{math.degrees(p[k]):.3g}" for k in ("rx_rad", "ry_rad", "rz_rad"))
            + " deg, xyz "
            + ", ".join(f"{p[k] * 1e3:.3g}" for k in ("tx_m", "ty_m", "tz_m"))
            + " mm in its depth frame)"
        )
    elif name == "depth_noise_quadratic":
        c = p["noise_coeff_per_m"]
        what = (
            f"depth noise on {cam} is {c:.3g} z^2 /m, configured "
            f"{conf.get('noise_coeff_per_m', 0.0):.3g}"
            + _ci(f, "noise_coeff_per_m", lambda v: f"{v:.3g}")
        )
    elif name == "depth_dropout":
        parts = []
        if "range_max_m" in p:
            parts.append(
                f"no depth beyond {p['range_max_m']:.3g} m"
                + _ci(f, "range_max_m", lambda v: f"{v:.3g} m")
            )
        if "range_min_m" in p:
            parts.append(
                f"none nearer than {p['range_min_m']:.3g} m"
                + _ci(f, "range_min_m", lambda v: f"{v:.3g} m")
            )
        if "max_incidence_deg" in p:
            parts.append(
                f"none beyond {p['max_incidence_deg']:.3g} deg incidence"
                + _ci(f, "max_incidence_deg", lambda v: f"{v:.3g} deg")
            )
        what = f"{cam}: " + "; ".join(parts)
    else:
        what = f"{name} on {cam}: {p}"
    mm = lambda v: f"{float(v) * 1e3:.3g} mm"  # noqa: E731
    return (
        f"{name}: {what}; held-out depth error {mm(f['heldout_rms_before'])} -> "
        f"{mm(f['heldout_rms_after'])}, noise floor {mm(f['noise_floor_rms'])}"
    )


def mcap_summary(diag: McapDiagnosis) -> list[str]:
    """The console lines."""
    lines: list[str] = []
    for f in diag.report["findings"]:  # type: ignore[attr-defined]
        if f["effect"] == "braking_delay":
            p, ci = f["parameters"], f["parameter_ci"]
            lines.append(
                f"robot/joint_state: braking_delay: the robot stops "
                f"{p['braking_delay_s'] * 1e3:.3g} ms later (95% CI "
                f"{ci['braking_delay_s'][0] * 1e3:.3g} - {ci['braking_delay_s'][1] * 1e3:.3g} ms) "
                f"and brakes at {p['brake_decel_ratio']:.3g}x the configured deceleration; "
                f"held-out error in the stops {f['heldout_rms_before'] * 1e3:.3g} mrad -> "
                f"{f['heldout_rms_after'] * 1e3:.3g} mrad"
            )
    for key, d in diag.joints.items():
        for line in joint_lines(d)[:-1]:
            lines.append(f"{key}: {line}")
    joint_stream = diag.report["streams"].get("robot/joint_state")  # type: ignore[attr-defined]
    if isinstance(joint_stream, dict):
        lines += [f"robot/joint_state: {x}" for x in torque_lines(joint_stream.get("torques"))]
    for cd in diag.cameras.values():
        for f in cd.findings:
            lines.append(camera_line(f))
        for a in cd.ambiguous:
            fits = a["fits"]
            lines.append("ambiguous: " + " or ".join(camera_line(v) for v in fits.values()))  # type: ignore[attr-defined]
    r = diag.report
    streams: dict[str, object] = r["streams"]  # type: ignore[assignment]
    for key in ("sim/truth/markers", "tracking/arm", "human/skeletons", "sim/truth/skeletons"):
        s = streams.get(key)
        if isinstance(s, dict) and s.get("points"):
            lines.append(
                f"{key}: RMS {float(s['rms_m']) * 1e3:.3g} mm against the re-simulation"
                + ("" if s["consistent"] else " (not noise)")
            )
    for u in r.get("unexplained", []):  # type: ignore[attr-defined]
        unit = unit_of(u["channel"])
        lines.append(
            f"unexplained: {u['stream']}:{u['channel']}: {u['evidence']}; held-out RMS "
            f"{unit.format(u['heldout_rms'])}, noise floor {unit.format(u['noise_floor_rms'])}"
        )
    n_f, n_a = len(r["findings"]), len(r["ambiguous"])  # type: ignore[arg-type]
    n_u = len(r.get("unexplained", []))  # type: ignore[arg-type]
    lines.append(f"verdict: {r['verdict']} ({n_f} findings, {n_a} ambiguous, {n_u} unexplained)")
    return lines


def _camera_plots(cd: CameraDiagnosis) -> list[str]:
    data = cd.data
    idx = np.arange(len(data.z))
    parts = []
    final = evaluate(data, cd.final.x, idx, cd.final.window)
    for k, step in enumerate(cd.steps):
        spec = CAMERA_EFFECTS[step.chosen]
        before = evaluate(data, step.before.x, idx, step.before.window)
        ok = before.geometry.valid & final.geometry.valid
        pres = ok & before.present & final.present
        parts.append(f"<h3>{html.escape(cd.camera)}: {html.escape(step.chosen)}</h3>")
        parts.append(f"<p>{html.escape(spec.description)}</p>")
        if spec.kind == "dropout":
            edges = np.quantile(before.mean[ok], np.linspace(0, 1, 25))
            b = np.clip(np.searchsorted(edges, before.mean[ok]) - 1, 0, len(edges) - 2)
            centres = 0.5 * (edges[:-1] + edges[1:])
            miss = ~before.present[ok]
            meas = np.array(
                [miss[b == i].mean() if (b == i).any() else np.nan for i in range(len(centres))]
            )
            pb = np.array(
                [
                    np.mean(1 - before.p_valid[ok][b == i]) if (b == i).any() else np.nan
                    for i in range(len(centres))
                ]
            )
            pa = np.array(
                [
                    np.mean(1 - final.p_valid[ok][b == i]) if (b == i).any() else np.nan
                    for i in range(len(centres))
                ]
            )
            parts.append(
                scatter_svg(
                    [
                        ("measured", centres, meas),
                        ("model before", centres, pb),
                        ("final model", centres, pa),
                    ],
                    "depth (m)",
                    "fraction of pixels without depth",
                    f"{step.chosen}: missing depth vs depth",
                )
            )
            continue
        rb = (before.zm - before.mean)[pres]
        ra = (final.zm - final.mean)[pres]
        if spec.kind == "noise":
            x = before.mean[pres]
            parts.append(
                scatter_svg(
                    [
                        ("model before", x, rb / before.sigma[pres]),
                        ("final model", x, ra / final.sigma[pres]),
                    ],
                    "depth (m)",
                    "residual / the model's noise sigma",
                    f"{step.chosen}: normalised residual vs depth",
                )
            )
            continue
        if spec.exposed_by == "image_radius":
            x, label = data.radius[pres], "normalised image radius"
        elif spec.exposed_by == "image_position":
            x, label = data.px[pres, 0], "image column (px)"
        else:
            x, label = before.mean[pres], "depth (m)"
        parts.append(
            scatter_svg(
                [("before", x, rb * 1e3), ("after (final model)", x, ra * 1e3)],
                label,
                "depth residual (mm)",
                f"{step.chosen}: residual vs {label}",
            )
        )
        del k
    return parts


def _html(diag: McapDiagnosis, lines: list[str]) -> str:
    r = diag.report
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>hricell diagnosis</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}"
        "td,th{padding:2px 8px;text-align:left}pre{background:#f4f4f4;padding:8px}</style>",
        "</head><body>",
        f"<h1>Diagnosis of {html.escape(str(r['recording']))}: "
        f"{html.escape(str(r['verdict']))}</h1>",
        "<pre>" + html.escape("\n".join(lines)) + "</pre>",
    ]
    b = diag.braking
    meas = diag.joints_measured
    if (
        b is not None
        and meas is not None
        and any(
            f["effect"] == "braking_delay"
            for f in r["findings"]  # type: ignore[attr-defined]
        )
    ):
        from diagnosis.braking import at_times

        t = meas.t_ns
        sel = np.zeros(len(t), dtype=bool)
        t0 = int(b.baseline.t_ns[0])
        for w0, w1 in b.windows_s:
            sel |= (t >= t0 + w0 * 1e9) & (t <= t0 + w1 * 1e9)
        ts = (t[sel] - t0) / 1e9
        worst = [
            np.max(np.abs(meas.values[sel] - at_times(e, t[sel])), axis=1) * 1e3
            for e in (b.baseline, b.expected)
        ]
        parts.append("<h2>robot/joint_state: braking_delay</h2>")
        parts.append(
            scatter_svg(
                [("as configured", ts, worst[0]), ("fitted braking", ts, worst[1])],
                "time (s)",
                "largest joint residual (mrad)",
                "braking_delay: residual in the protective stops",
            )
        )
    for key, d in diag.joints.items():
        if d.steps:
            parts.append(f"<h2>{html.escape(key)}</h2>")
            for i, step in enumerate(d.steps):
                parts.append(f"<h3>{html.escape(step.chosen)}</h3>")
                parts.append(joint_plot(d, i))
    for cd in diag.cameras.values():
        parts.append(f"<h2>camera/{html.escape(cd.camera)}/depth</h2>")
        parts.append(
            f"<p>{cd.frames_used} of {cd.frames_total} frames, {len(cd.data.z)} samples "
            f"({len(cd.data.held)} held out)</p>"
        )
        parts += _camera_plots(cd)
        loc = cd.locate
        parts.append(
            "<table><tr><th>depth bin (m)</th><th>samples</th><th>chi2/dof</th>"
            "<th>mean (sigma)</th><th>missing</th><th>expected missing</th></tr>"
        )
        for row in loc["depth_m"]:  # type: ignore[attr-defined]
            parts.append(
                f"<tr><td>{row['from']:.1f}-{row['to']:.1f}</td><td>{row['samples']}</td>"
                f"<td>{row['chi2_per_dof']:.3g}</td><td>{row['mean_sigma']:.3g}</td>"
                f"<td>{row['missing_fraction']:.3g}</td><td>{row['expected_missing_fraction']:.3g}</td></tr>"
            )
        parts.append("</table>")
    if r["warnings"]:
        parts.append("<h2>Warnings</h2><pre>" + html.escape("\n".join(r["warnings"])) + "</pre>")  # type: ignore[arg-type]
    parts.append("</body></html>")
    return "\n".join(parts)


def write_mcap_report(diag: McapDiagnosis, out: Path) -> list[str]:
    """Write ``diagnosis.json`` and ``diagnosis.html``; the console lines."""
    lines = mcap_summary(diag)
    write_report_files(out, diag.report, _html(diag, lines))
    return lines
