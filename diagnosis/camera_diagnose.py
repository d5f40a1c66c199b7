"""The diagnosis of one camera's depth frames against the configured simulator.

Samples: in each kept frame, pixels on a grid (staggered from frame to frame)
where the room is seen away from depth edges and no moving solid of the
re-simulated world (arm, markers, parts, people, dilated by 12 pixels, up to 36
at the corners) is in
front; a measured depth far in front of the model (0.3 m + 10 %) is something the
re-simulation does not have (a person it does not know) and is left out. Held
out: image blocks of 32 x 32 pixels, 3 in 10 (the same blocks in every frame), so
the held-out part tests the fit at image positions and depths it did not see.

Locate: per depth bin (0.5 m), per band of image radius and per frame, the
residual against the model in noise sigmas (chi-square per dof, mean) and the
fraction of pixels without data against the fraction expected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import stats
from scipy.ndimage import distance_transform_edt

from diagnosis.camera_effects import CAMERA_EFFECTS, CameraData, Window, evaluate
from diagnosis.camera_fit import CameraFit
from diagnosis.camera_model import PARAMS, StaticView, baseline_params, geometry
from diagnosis.camera_select import CameraStep, select_camera
from diagnosis.recording import DepthFrames
from sensors.pinhole import pixel_rays
from sim.raycast import Raycaster

__all__ = ["CameraDiagnosis", "camera_samples", "depth_rms", "diagnose_camera", "locate_camera"]

Array = NDArray[np.float64]

STRIDE = 10
BLOCK = 32
HELD = (2, 5, 8)
DILATE_PX = 12
DILATE_CORNER_PX = 24  # more at the image corners (cubed radius)


@dataclass
class CameraDiagnosis:
    """One camera's result."""

    camera: str
    data: CameraData
    final: CameraFit
    steps: list[CameraStep]
    locate: dict[str, object]
    findings: list[dict[str, object]]
    ambiguous: list[dict[str, object]]
    frames_used: int
    frames_total: int


def _moving_mask(view: StaticView, rc: Raycaster, moving: Array | None) -> NDArray[np.bool_]:
    h, w = view.k.height, view.k.width
    if moving is None or not len(moving):
        return np.zeros((h, w), dtype=bool)
    buf = rc.render(moving, np.asarray(np.linalg.inv(view.base_T_depth), dtype=np.float64))
    hit = np.isfinite(buf.depth_m)
    if not hit.any():
        return hit
    # the margin grows towards the corners, where a lens or pose error the config
    # does not know moves the measured image furthest (k1 = 0.15: about 30 px)
    v, u = np.mgrid[0:h, 0:w]
    r = np.hypot((u - view.k.cx) / view.k.fx, (v - view.k.cy) / view.k.fy)
    margin = DILATE_PX + DILATE_CORNER_PX * (r / max(float(r.max()), 1e-9)) ** 3
    return np.asarray(distance_transform_edt(~hit) <= margin)


def camera_samples(
    view: StaticView,
    frames: DepthFrames,
    moving: dict[int, Array],
    t0_ns: int,
) -> CameraData:
    """The samples of ``frames`` (module docstring)."""
    k = view.k
    rc = Raycaster(pixel_rays(k), k.fx, k.fy, k.cx, k.cy, margin_px=8.0)
    base = baseline_params(view)
    xs, ys, zs, ts, us, vs = [], [], [], [], [], []
    for f, (stamp, img) in enumerate(zip(frames.stamps_ns, frames.images_m, strict=True)):
        if img.shape != (k.height, k.width):
            continue
        du, dv = (3 * f) % STRIDE, (7 * f) % STRIDE
        v, u = np.mgrid[dv : k.height : STRIDE, du : k.width : STRIDE]
        u, v = u.ravel(), v.ravel()
        mask = _moving_mask(view, rc, moving.get(stamp))
        keep = ~mask[v, u]
        u, v = u[keep], v[keep]
        xd, yd = (u - k.cx) / k.fx, (v - k.cy) / k.fy
        z = img[v, u]
        g = geometry(view, xd, yd, base, min_edge_px=3.0)
        m = base[0] * g.z_m + base[1]
        foreign = (z > 0) & (z < m - 0.3 - 0.1 * np.nan_to_num(m))
        ok = g.valid & ~foreign
        xs.append(xd[ok])
        ys.append(yd[ok])
        zs.append(z[ok])
        ts.append(np.full(int(ok.sum()), (stamp - t0_ns) / 1e9))
        us.append(u[ok])
        vs.append(v[ok])

    def cat(parts: list[Array]) -> Array:
        return np.concatenate(parts).astype(float) if parts else np.zeros(0)

    u_all, v_all = cat(us), cat(vs)
    # in image order: the intersections then read the room's image nearly in sequence
    order = np.lexsort((u_all, v_all))
    u_all, v_all = u_all[order], v_all[order]
    blk = ((u_all // BLOCK) + 3 * (v_all // BLOCK)).astype(np.int64) % 10
    held = np.isin(blk, HELD)
    return CameraData(
        view,
        cat(xs)[order],
        cat(ys)[order],
        cat(zs)[order],
        cat(ts)[order],
        np.column_stack([u_all, v_all]) if len(u_all) else np.zeros((0, 2)),
        np.flatnonzero(~held),
        np.flatnonzero(held),
        base,
    )


def _bins(values: Array, edges: Array) -> NDArray[np.int64]:
    out: NDArray[np.int64] = np.clip(
        np.searchsorted(edges, values, side="right") - 1, 0, len(edges) - 2
    )
    return out


def locate_camera(data: CameraData, x: Array, window: Window | None = None) -> dict[str, object]:
    """Where the residual against parameters ``x`` is not noise (module docstring)."""
    idx = np.arange(len(data.z))
    ev = evaluate(data, x, idx, window)
    ok = ev.geometry.valid
    pres = ok & ev.present
    zr = np.where(pres, (ev.zm - ev.mean) / ev.sigma, np.nan)
    depth = np.nan_to_num(ev.mean, nan=0.0)
    out: dict[str, object] = {}
    top = (
        max(1.0, math.ceil(float(np.nanmax(np.where(ok, depth, np.nan))) * 2) / 2)
        if ok.any()
        else 1.0
    )
    groups = {
        "depth_m": (depth, np.arange(0.0, top + 0.5, 0.5)),
        "image_radius": (
            data.radius,
            np.quantile(data.radius, np.linspace(0, 1, 6))
            if len(data.radius)
            else np.array([0.0, 1.0]),
        ),
        "frame_time_s": (data.t_s, np.unique(data.t_s) if len(data.t_s) else np.array([0.0])),
    }
    for gname, (vals, edges) in groups.items():
        if gname == "frame_time_s":
            edges = np.append(edges, edges[-1] + 1e-6)
        b = _bins(vals, edges)
        rows = []
        n_bins = len(edges) - 1
        for i in range(n_bins):
            sel = ok & (b == i)
            if not sel.any():
                continue
            zi = zr[sel & pres]
            zi = zi[np.isfinite(zi) & (np.abs(zi) < 8.0)]
            n = len(zi)
            chi2 = float(np.sum(zi * zi))
            missing = float((~ev.present[sel]).mean())
            expect = float(np.mean(1 - ev.p_valid[sel]))
            p = float(stats.chi2.sf(chi2, n)) if n else 1.0
            rows.append(
                {
                    "from": float(edges[i]),
                    "to": float(edges[i + 1]),
                    "samples": int(sel.sum()),
                    "chi2_per_dof": chi2 / n if n else float("nan"),
                    "mean_sigma": float(np.mean(zi)) if n else float("nan"),
                    "missing_fraction": missing,
                    "expected_missing_fraction": expect,
                    "not_noise": bool(p < 1e-3 / max(n_bins, 1)),
                }
            )
        out[gname] = rows
    zz = zr[np.isfinite(zr)]
    zz = zz[np.abs(zz) < 8.0]
    out["overall"] = {
        "samples": int(ok.sum()),
        "chi2_per_dof": float(np.mean(zz * zz)) if len(zz) else float("nan"),
        "missing_fraction": float((~ev.present[ok]).mean()) if ok.any() else float("nan"),
        "expected_missing_fraction": float(np.mean(1 - ev.p_valid[ok]))
        if ok.any()
        else float("nan"),
    }
    return out


def depth_rms(
    data: CameraData, x: Array, idx: NDArray[np.int64], window: Window | None = None
) -> tuple[float, float]:
    """(RMS residual over pixels with data, RMS of the model's noise there), m."""
    ev = evaluate(data, x, idx, window)
    ok = ev.geometry.valid & ev.present
    r = (ev.zm - ev.mean)[ok]
    s = ev.sigma[ok]
    keep = np.abs(r) < 8.0 * s + 0.05  # the outliers the likelihood does not fit either
    return float(np.sqrt(np.mean(r[keep] ** 2))) if keep.any() else 0.0, float(
        np.sqrt(np.mean(s[keep] ** 2))
    ) if keep.any() else 0.0


def _merged(rows: object) -> list[list[float]]:
    """The bins flagged as not noise, adjacent ones merged into spans."""
    out: list[list[float]] = []
    for r in rows:  # type: ignore[attr-defined]
        if not r["not_noise"]:
            continue
        if out and abs(out[-1][1] - r["from"]) < 1e-9:
            out[-1][1] = r["to"]
        else:
            out.append([r["from"], r["to"]])
    return out


def _params_of(name: str, fit: CameraFit) -> dict[str, float]:
    return {p: float(fit.x[PARAMS.index(p)]) for p in CAMERA_EFFECTS[name].params}


def _finding(
    cd: CameraData, step: CameraStep, final: CameraFit, name: str, camera: str
) -> dict[str, object]:
    fit = step.candidates.get(name, step.fit)
    spec = CAMERA_EFFECTS[name]
    src = final if name in final.effects else fit
    params = _params_of(name, src)
    ci = {p: list(src.ci.get(p, (math.nan, math.nan))) for p in spec.params}
    if name == "depth_dropout":  # only the thresholds that moved
        moved = {p: v for p, v in params.items() if v != float(cd.base[PARAMS.index(p)])}
        params = moved or params
        ci = {p: ci[p] for p in params}
    every = np.arange(len(cd.z))
    rb, _ = depth_rms(cd, step.before.x, every, step.before.window)
    ra, _ = depth_rms(cd, fit.x, every, fit.window)
    hb, nb = depth_rms(cd, step.before.x, cd.held, step.before.window)
    ha, na = depth_rms(cd, fit.x, cd.held, fit.window)
    gain = step.gains.get(name, float("nan"))
    loc = locate_camera(cd, step.before.x, step.before.window)
    region: dict[str, object] = {k: _merged(loc[k]) for k in ("depth_m", "image_radius")}
    windows = _merged(loc["frame_time_s"])
    where: dict[str, object] = {"time_windows": windows, "region": region}
    if src.window is not None and src.window.effect == name:
        where["effect_window_s"] = [src.window.start_s, src.window.end_s]
    return {
        "effect": name,
        "channels": [f"camera/{camera}/depth"],
        "where": where,
        "parameters": params,
        "parameter_ci": ci,
        "configured": {p: float(cd.base[PARAMS.index(p)]) for p in params},
        "rms_before": rb,
        "rms_after": ra,
        "heldout_rms_before": hb,
        "heldout_rms_after": ha,
        "noise_floor_rms": na,
        "noise_floor_rms_before": nb,
        "evidence": f"held-out -2 log L gain {gain:.4g} over the model without it, BIC "
        f"penalty included ({len(spec.params)} parameter(s); exposed by "
        f"{spec.exposed_by.replace('_', ' ')})",
    }


def diagnose_camera(
    view: StaticView,
    frames: DepthFrames,
    moving: dict[int, Array],
    t0_ns: int,
    candidates: list[str] | None = None,
) -> CameraDiagnosis:
    """Diagnose one camera's depth against the configured simulator, with the camera
    effects ``candidates`` (all of them if None)."""
    cd = camera_samples(view, frames, moving, t0_ns)
    if len(cd.train) < 200 or len(cd.held) < 100:
        raise ValueError(
            f"camera {frames.camera}: only {len(cd.z)} usable depth samples in "
            f"{len(frames.stamps_ns)} frames (is the config's camera pose right?)"
        )
    final, steps = select_camera(cd, candidates)
    locate = locate_camera(cd, cd.base)
    findings: list[dict[str, object]] = []
    ambiguous: list[dict[str, object]] = []
    for s in steps:
        f = _finding(cd, s, final, s.chosen, frames.camera)
        if s.ambiguous_with:
            fits = {s.chosen: f}
            for other in s.ambiguous_with:
                fits[other] = _finding(cd, s, final, other, frames.camera)
            ambiguous.append(
                {
                    "effects": sorted(fits),
                    "fits": fits,
                    "evidence": "held-out scores within "
                    f"{max(abs(s.gains[s.chosen] - s.gains[o]) for o in s.ambiguous_with):.3g}"
                    " (-2 log L): this data cannot tell them apart",
                }
            )
        else:
            findings.append(f)
    return CameraDiagnosis(
        frames.camera,
        cd,
        final,
        steps,
        locate,
        findings,
        ambiguous,
        len(frames.stamps_ns),
        frames.total,
    )
