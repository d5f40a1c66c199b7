"""The report: ``diagnosis.json``, a self-contained ``diagnosis.html`` with residual
plots before/after against the variable that exposes each effect, and one console
line per finding."""

from __future__ import annotations

import html
import json
import math
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from diagnosis.channels import unit_of
from diagnosis.diagnose import Diagnosis
from diagnosis.effects import EFFECTS
from diagnosis.plots import scatter_svg

__all__ = ["format_value", "summary_lines", "torque_lines", "write_report"]

Array = NDArray[np.float64]


def format_value(name: str, v: float) -> str:
    """A parameter in a readable unit."""
    if name.endswith("_s"):
        return f"{v * 1e3:.3g} ms"
    if name.endswith("rad_per_nm"):
        return f"{v * 1e6:.3g} urad/Nm"
    if name.endswith("_rad"):
        return f"{v * 1e3:.3g} mrad"
    if name.endswith("_ppm"):
        return f"{v:.3g} ppm"
    return f"{v:.4g}"


def _shown(channel: str, v: float) -> str:
    """A value of ``channel`` in its printed unit (``mrad`` for ``_rad``, ``mm`` for
    ``_m``, ...)."""
    return unit_of(channel).format(v)


def _param_text(f: dict[str, object]) -> str:
    params = f["parameters"]
    cis = f["parameter_ci"]
    assert isinstance(params, dict) and isinstance(cis, dict)
    parts = []
    for name, value in params.items():
        if isinstance(value, dict):
            # Every joint with the effect, largest first, each with its interval.
            big = {k: v for k, v in value.items() if abs(v) > 0.0}
            top = sorted(big.items(), key=lambda kv: -abs(kv[1]))
            ci = cis[name]
            parts.append(
                ", ".join(
                    f"{k} {format_value(name, v)} ({format_value(name, ci[k][0])}"
                    f" - {format_value(name, ci[k][1])})"
                    for k, v in top
                )
            )
        else:
            lo, hi = cis[name]
            parts.append(
                f"{format_value(name, value)} (95% CI {format_value(name, lo)}"
                f" - {format_value(name, hi)})"
            )
    return "; ".join(parts)


def torque_lines(torques: object) -> list[str]:
    """One console line per torque channel of a ``torques`` report entry (none if
    ``torques`` is not one)."""
    lines = []
    payload = torques.get("payload") if isinstance(torques, dict) else None
    if isinstance(payload, dict):
        m, c = payload["mass_kg"], payload["com_m"]
        com = ", ".join(
            f"{v * 1e3:.3g} ({lo * 1e3:.3g} - {hi * 1e3:.3g})"
            for v, (lo, hi) in zip(c["value"], c["ci"], strict=True)
        )
        lines.append(
            f"torque payload: {m['value']:.4g} kg ({m['ci'][0]:.4g} - {m['ci'][1]:.4g}) "
            f"at [{com}] mm in the flange frame"
        )
    latency = torques.get("latency_s") if isinstance(torques, dict) else None
    if isinstance(latency, dict):
        lo, hi = latency["ci"]
        lines.append(
            f"torque latency: the torques read {latency['value'] * 1e3:.3g} ms after the "
            f"motion ({lo * 1e3:.3g} - {hi * 1e3:.3g} ms), every joint"
        )
    for f in torques["channels"] if isinstance(torques, dict) else []:
        terms = "; ".join(
            f"{k} {t['value']:.4g} {t['unit']} ({t['ci'][0]:.4g} - {t['ci'][1]:.4g})".replace(
                "  ", " "
            )
            for k, t in f["terms"].items()
        )
        lines.append(
            f"torque {f['channel']}: {terms or 'the model alone'}; held-out error "
            f"{f['heldout_rms_before']:.3g} -> {f['heldout_rms_after']:.3g} N m, noise floor "
            f"{f['noise_floor_rms']:.3g} N m"
        )
    return lines


def summary_lines(diag: Diagnosis) -> list[str]:
    """One line per finding, ambiguity, unexplained channel and the verdict."""
    r = diag.report
    lines = []
    for f in r["findings"]:  # type: ignore[attr-defined]
        chans = f["channels"]
        where = chans[0] if len(chans) == 1 else f"{chans[0]}..{chans[-1]} ({len(chans)} channels)"
        c = chans[0]
        lines.append(
            f"{f['effect']}: {_param_text(f)} on {where}; held-out error "
            f"{_shown(c, f['heldout_rms_before'])} -> {_shown(c, f['heldout_rms_after'])}, "
            f"noise floor {_shown(c, f['noise_floor_rms'])}"
        )
    for a in r["ambiguous"]:  # type: ignore[attr-defined]
        fits = "; ".join(f"{k} {_param_text(v)}" for k, v in a["fits"].items())
        lines.append(f"ambiguous: {' or '.join(a['effects'])} ({fits}); {a['evidence']}")
    lines += torque_lines(r.get("torques"))
    for u in r.get("unexplained", []):  # type: ignore[attr-defined]
        c = u["channel"]
        spans = ", ".join(f"{a:.1f}-{b:.1f} s" for a, b in u["time_windows"][:4])
        lines.append(
            f"unexplained: {c}: {u['evidence']}; held-out RMS {_shown(c, u['heldout_rms'])}, "
            f"noise floor {_shown(c, u['noise_floor_rms'])}; in {spans}"
        )
    per_unit: dict[str, list[str]] = {}
    for c in diag.channels:
        per_unit.setdefault(unit_of(c).shown, []).append(c)
    levels = "; ".join(
        f"{_shown(cs[0], _rms_of(r, 'heldout_rms_per_channel', cs))} vs noise floor "
        f"{_shown(cs[0], _rms_of(r, 'noise_floor_per_channel', cs))}"
        + (f" ({unit or 'unitless'} channels)" if len(per_unit) > 1 else "")
        for unit, cs in per_unit.items()
    )
    lines.append(
        f"verdict: {r['verdict']}; held-out RMS {levels}"
        + ("" if r["heldout_consistent_with_noise"] else " (residual still not white noise)")
    )
    return lines


def _rms_of(r: dict[str, object], key: str, channels: list[str]) -> float:
    per = r[key]
    assert isinstance(per, dict)
    return float(np.sqrt(np.mean([float(per[c]) ** 2 for c in channels])))


def _plot(diag: Diagnosis, step_index: int) -> str:
    step = diag.steps[step_index]
    data = diag.data
    spec = EFFECTS[step.chosen]
    gain = step.before.held_per_channel - step.fit.held_per_channel
    j = int(np.argmax(gain))
    before = diag.residual(step.before.effects)[:, j]
    after = diag.residual(diag.final.effects)[:, j]
    name = diag.channels[j]
    if spec.exposed_by == "velocity":
        si = unit_of(name).si
        x, label = data.ctx.velocity[:, j], f"expected velocity of {name} ({si or '1'}/s)"
    elif spec.exposed_by == "gravity_torque" and data.ctx.gravity is not None:
        x = np.interp(data.ctx.t, data.ctx.grid_t, data.ctx.gravity[:, j])
        label = f"gravity torque on {name} (N m)"
    else:
        x, label = data.ctx.t, "time (s)"
    unit = unit_of(name)
    return scatter_svg(
        [("before", x, before * unit.scale), ("after (final model)", x, after * unit.scale)],
        label,
        f"residual of {name} ({unit.shown or 'unitless'})",
        f"{step.chosen}: residual vs {spec.exposed_by.replace('_', ' ')}",
    )


def _html(diag: Diagnosis, lines: list[str]) -> str:
    r = diag.report
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>hricell diagnosis</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}"
        "td,th{padding:2px 8px;text-align:left}pre{background:#f4f4f4;padding:8px}</style>",
        "</head><body>",
        f"<h1>Diagnosis: {html.escape(str(r['verdict']))}</h1>",
        "<pre>" + html.escape("\n".join(lines)) + "</pre>",
    ]
    for i, step in enumerate(diag.steps):
        tag = "ambiguous" if step.ambiguous_with else "finding"
        parts.append(f"<h2>{tag} {i + 1}: {html.escape(step.chosen)}</h2>")
        parts.append(f"<p>{html.escape(EFFECTS[step.chosen].description)}</p>")
        parts.append(_plot(diag, i))
    t = diag.data.ctx.t
    r0 = diag.residual([])
    sigma = diag.noise_sigma
    parts.append("<h2>Residual over time, no effect (in noise sigmas)</h2>")
    z = np.sqrt(np.mean((r0 / sigma) ** 2, axis=1))
    zf = np.sqrt(np.mean((diag.residual(diag.final.effects) / sigma) ** 2, axis=1))
    parts.append(
        scatter_svg(
            [("ideal", t, z), ("final model", t, zf)],
            "time (s)",
            "RMS over channels (sigma)",
            "where",
        )
    )
    parts.append(
        "<h2>Channels</h2><table><tr><th>channel</th><th>unit</th><th>noise sigma</th>"
        "<th>rms</th><th>chi2/dof</th><th>lag-1 autocorr</th><th>consistent</th>"
        "<th>quantised</th><th>fitted</th></tr>"
    )
    for c in r["locate"]["channels"]:  # type: ignore[index]
        parts.append(
            f"<tr><td>{c['name']}</td><td>{c['unit']}</td><td>{c['noise_sigma']:.3g}</td>"
            f"<td>{c['rms']:.3g}</td><td>{c['chi2_per_dof']:.4g}</td>"
            f"<td>{c['lag1_autocorr']:.3f}</td><td>{c['consistent']}</td>"
            f"<td>{c['quantised']}</td><td>{c['fitted']}</td></tr>"
        )
    parts.append("</table>")
    if r["warnings"]:
        parts.append("<h2>Warnings</h2><pre>" + html.escape("\n".join(r["warnings"])) + "</pre>")  # type: ignore[arg-type]
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(diag: Diagnosis, out: Path) -> list[str]:
    """Write ``diagnosis.json`` and ``diagnosis.html`` into ``out``; the summary lines."""
    lines = summary_lines(diag)
    write_report_files(out, diag.report, _html(diag, lines))
    return lines


def write_report_files(out: Path, doc: object, page: str) -> None:
    """Write ``doc`` as ``out/diagnosis.json`` (strict JSON: non-finite numbers as null,
    numpy scalars and arrays as numbers and lists) and ``page`` as ``diagnosis.html``."""
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(_clean(doc), indent=2, default=_json, allow_nan=False)
    (out / "diagnosis.json").write_text(text + "\n")
    (out / "diagnosis.html").write_text(page)


def _clean(v: object) -> object:
    """Non-finite numbers as null (JSON has none)."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(float(v)) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def _json(v: object) -> object:
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return float(v)  # type: ignore[arg-type]
