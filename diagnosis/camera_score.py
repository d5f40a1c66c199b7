"""Scoring the MCAP mode on recordings with concealed camera effects
(``hricell diagnose-bench --camera``, ``hricell bench diagnosis``).

Each case is recorded to a temporary MCAP file (``mcap_cases.py``), diagnosed
with only the file and the config (the settings without the hidden effects), and
deleted. A case is correct when exactly the hidden effects are named, on any
channel (a joint finding on a camera case is a false one) and nothing is
ambiguous.

Parameter error: for an effect that changes the depth (scale bias, offset, lens
distortion, pose error) it is the error of the depth the fitted effect predicts,
relative to the depth change the true effect makes, RMS over the camera's
samples: that is the identifiable part (a pose error on a room of planes has
directions that do not change any depth, and k1, k2 trade off over the image).
The raw per-parameter errors are kept beside it. For the noise coefficient and
the dropout range it is the plain relative error of the parameter.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from diagnosis.camera_diagnose import CameraDiagnosis, depth_rms
from diagnosis.camera_effects import CAMERA_EFFECTS, Window, evaluate
from diagnosis.camera_model import PARAMS
from diagnosis.mcap_cases import ROBOTS_DIR, CameraCase, record_case
from diagnosis.mcap_mode import diagnose_recording
from diagnosis.score import CaseResult, Score

__all__ = ["run_camera_case", "run_camera_cases"]


def _signature_error(
    cd: CameraDiagnosis, name: str, truth: dict[str, float], window: tuple[float, float] | None
) -> float:
    data = cd.data
    idx = np.arange(len(data.z))
    base = data.base.copy()
    true_x, fit_x = base.copy(), base.copy()
    for p in CAMERA_EFFECTS[name].params:
        k = PARAMS.index(p)
        true_x[k] = truth.get(p, base[k])
        fit_x[k] = cd.final.x[k]
    fw = cd.final.window if cd.final.window and cd.final.window.effect == name else None
    tw = Window(name, *window) if window else None
    e0 = evaluate(data, base, idx).mean
    et = evaluate(data, true_x, idx, tw).mean
    ef = evaluate(data, fit_x, idx, fw).mean
    ok = np.isfinite(e0) & np.isfinite(et) & np.isfinite(ef)
    size = float(np.sqrt(np.mean((et[ok] - e0[ok]) ** 2)))
    return float(np.sqrt(np.mean((ef[ok] - et[ok]) ** 2))) / max(size, 1e-12)


def _raw_errors(cd: CameraDiagnosis, name: str, truth: dict[str, float]) -> dict[str, float]:
    out = {}
    for p, v in truth.items():
        f = float(cd.final.x[PARAMS.index(p)])
        ref = v - 1.0 if p == "scale" else v
        out[p] = abs(f - v) / max(abs(ref), 1e-12)
    return out


def run_camera_case(case: CameraCase, workdir: Path | None = None) -> CaseResult:
    """Record, diagnose and score one case."""
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        path = Path(tmp) / f"{case.name.replace('/', '_')}.mcap"
        settings = record_case(case, path)
        t0, c0 = time.perf_counter(), time.process_time()
        diag = diagnose_recording(path, settings, ROBOTS_DIR)
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    r = diag.report
    found = [str(f["effect"]) for f in r["findings"]]  # type: ignore[attr-defined]
    ambiguous = [list(a["effects"]) for a in r["ambiguous"]]  # type: ignore[attr-defined]
    cd = diag.cameras.get(case.camera)
    errors: dict[str, float] = {}
    raw: dict[str, object] = {}
    ratio = float("nan")
    if cd is not None:
        rms, noise = depth_rms(cd.data, cd.final.x, cd.data.held, cd.final.window)
        ratio = rms / max(noise, 1e-12)
        for name, truth in case.truth.items():
            if name not in cd.final.effects:
                continue
            kind = CAMERA_EFFECTS[name].kind
            if kind == "mean":
                errors[name] = _signature_error(cd, name, truth, case.window_s)
            else:
                errors[name] = max(_raw_errors(cd, name, truth).values())
            raw[name] = _raw_errors(cd, name, truth)
    b = diag.braking
    if "braking_delay" in case.truth and b is not None and "braking_delay" in found:
        tr = case.truth["braking_delay"]
        raw["braking_delay"] = {
            "braking_delay_s": abs(b.delay_s - tr["braking_delay_s"]) / tr["braking_delay_s"],
            "brake_decel_ratio": abs(b.ratio - tr["brake_decel_ratio"]) / tr["brake_decel_ratio"],
        }
        errors["braking_delay"] = max(raw["braking_delay"].values())  # type: ignore[attr-defined]
        # the held-out figure of a braking case is the joint stream's, in the stops
        ratio = b.heldout_rms_after / max(b.noise_floor_rms, 1e-12)
    params = {
        str(f["effect"]): f["parameters"]
        for f in r["findings"]  # type: ignore[attr-defined]
    }
    res = CaseResult(
        case,  # type: ignore[arg-type]
        found,
        ambiguous,
        errors,
        ratio,
        seconds,
        case.duration_s / 60.0,
        params | {"raw_errors": raw},
        cpu,
    )
    return res


def run_camera_cases(cases: list[CameraCase], progress: object = None) -> Score:
    """Run every case (``progress(result)`` after each)."""
    results = []
    for c in cases:
        res = run_camera_case(c)
        results.append(res)
        if callable(progress):
            progress(res)
    return Score(results)
