"""The cameras in the MCAP mode: each camera's recorded depth against the room as the
config's camera sees it (:mod:`diagnosis.camera_diagnose`), checked against the config
first (its size, its camera_info), and listed unexplained when the camera effects
leave its held-out depth above 1.2x the camera model's noise."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from diagnosis.camera_diagnose import CameraDiagnosis, depth_rms, diagnose_camera
from diagnosis.camera_model import static_view
from diagnosis.recording import RecordedStreams
from diagnosis.unexplained import MAX_RATIO
from sim.scene import SimSettings

__all__ = ["CameraResults", "diagnose_cameras"]


@dataclass
class CameraResults:
    """The cameras' part of a recording's diagnosis."""

    cameras: dict[str, CameraDiagnosis] = field(default_factory=dict)
    findings: list[dict[str, object]] = field(default_factory=list)
    ambiguous: list[dict[str, object]] = field(default_factory=list)
    unexplained: list[dict[str, object]] = field(default_factory=list)
    streams: dict[str, object] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def diagnose_cameras(
    recording: str,
    settings: SimSettings,
    rec: RecordedStreams,
    moving: dict[int, NDArray[np.float64]],
    start: int,
    camera_candidates: list[str] | None = None,
) -> CameraResults:
    """Every recorded camera's depth against the configured one.

    Args:
        recording: The recording's name, for the messages.
        settings: The cell's simulator settings (its cameras and room).
        rec: The recording's streams.
        moving: The re-simulation's moving solids per frame stamp, masked out.
        start: The recording's origin, ns.
        camera_candidates: The camera effects tried (all if None).
    """
    out = CameraResults()
    specs = {c.name: c for c in settings.cameras}
    for cam, fr in rec.depth.items():
        key = f"camera/{cam}/depth"
        if cam not in specs:
            out.warnings.append(
                f"{recording}:{key}: no camera {cam!r} in the config; not diagnosed"
            )
            continue
        if not fr.stamps_ns:
            continue
        spec = specs[cam]
        if fr.intrinsics is not None and (fr.intrinsics.width, fr.intrinsics.height) != (
            spec.depth.width,
            spec.depth.height,
        ):
            out.warnings.append(
                f"{recording}:{key}: frames are {fr.intrinsics.width}x"
                f"{fr.intrinsics.height}, the config's camera {spec.depth.width}x"
                f"{spec.depth.height}; not diagnosed"
            )
            continue
        k_rec, k_cfg = fr.intrinsics, spec.depth
        if k_rec is not None and (
            max(abs(k_rec.fx - k_cfg.fx), abs(k_rec.fy - k_cfg.fy)) > 0.5
            or max(abs(k_rec.cx - k_cfg.cx), abs(k_rec.cy - k_cfg.cy)) > 0.5
            or max(abs(a - b) for a, b in zip(k_rec.dist, k_cfg.dist, strict=True)) > 1e-6
        ):
            out.warnings.append(
                f"{recording}:{key}: its camera_info (fx {k_rec.fx:.1f}, cx {k_rec.cx:.1f}, "
                f"dist {list(k_rec.dist)}) differs from the config's; the config is the "
                "model under test"
            )
        try:
            cd = diagnose_camera(static_view(spec, settings), fr, moving, start, camera_candidates)
        except ValueError as exc:
            out.warnings.append(f"{recording}:{key}: {exc}")
            continue
        out.cameras[cam] = cd
        out.findings += cd.findings
        out.ambiguous += [dict(a, stream=key) for a in cd.ambiguous]
        rms, noise = depth_rms(cd.data, cd.final.x, cd.data.held)
        out.streams[key] = {
            "frames_used": cd.frames_used,
            "frames_total": cd.frames_total,
            "samples": len(cd.data.z),
            "heldout_samples": len(cd.data.held),
            "heldout_rms": rms,
            "noise_floor_rms": noise,
            "unit": "m",
            "locate": cd.locate,
        }
        if rms > MAX_RATIO * noise:
            span = ((min(fr.stamps_ns) - start) / 1e9, (max(fr.stamps_ns) - start) / 1e9)
            out.unexplained.append(
                {
                    "stream": key,
                    "channel": "depth_m",
                    "unit": "m",
                    "time_windows": [span],
                    "heldout_rms": rms,
                    "noise_floor_rms": noise,
                    "evidence": f"held-out depth RMS {rms / noise:.3g}x the camera model's "
                    "noise after the camera effects: no candidate explains it",
                }
            )
    return out
