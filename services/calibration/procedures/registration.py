"""Depth <-> RGB registration of one Kinect from board views seen by both cameras."""

from __future__ import annotations

import dataclasses

import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.errors import CalibrationError
from bus.messages import CameraInfo, Message, RawImage
from sensors.calibration.board import BoardSpec, Detection, detect
from sensors.calibration.frames import grey_image
from sensors.calibration.registration import estimate_rgb_T_depth, pixel_gaps
from sensors.pinhole import Intrinsics
from services.calibration.procedures.procedure import (
    KnownIntrinsics,
    Procedure,
    Solution,
    check_size,
)

__all__ = [
    "RegistrationProcedure",
]

Array = NDArray[np.float64]


class RegistrationProcedure(Procedure):
    """RGB <-> depth registration from board views seen by the IR and the colour camera.

    Args:
        spec: The board.
        camera: Camera name.
        k_rgb: Colour intrinsics (else from ``rgb_camera_info``).
        k_ir: IR/depth intrinsics (else from ``camera_info``; IR and depth are one sensor).
        max_pair_gap_s: An IR and an RGB frame further apart than this are not a pair.
        min_views: Pairs needed.
    """

    kind = "registration"

    def __init__(
        self,
        spec: BoardSpec,
        camera: str,
        k_rgb: Intrinsics | None = None,
        k_ir: Intrinsics | None = None,
        max_pair_gap_s: float = 0.05,
        min_views: int = 3,
    ) -> None:
        super().__init__(camera)
        self.spec = spec
        self.k_rgb = KnownIntrinsics(self.stream("rgb_camera_info"), k_rgb)
        self.k_ir = KnownIntrinsics(self.stream("camera_info"), k_ir)
        self.max_pair_gap_ns = int(max_pair_gap_s * 1e9)
        self.min_views = min_views
        self.views: dict[str, list[tuple[int, Detection]]] = {"rgb": [], "ir": []}

    def inputs(self) -> dict[str, type[Message]]:
        return {
            self.stream("rgb"): RawImage,
            self.stream("ir"): RawImage,
            self.stream("camera_info"): CameraInfo,
            self.stream("rgb_camera_info"): CameraInfo,
        }

    def add_view(self, which: str, stamp_ns: int, image: NDArray[np.uint8], name: str) -> None:
        """Add an image (``which`` = ``rgb`` or ``ir``) taken at ``stamp_ns``."""
        try:
            self.views[which].append((stamp_ns, detect(self.spec, image, name)))
        except CalibrationError:
            self.counts.reject(f"board not found in the {which} image")

    def _add(self, stream: str, msg: Message) -> None:
        if isinstance(msg, CameraInfo):
            (self.k_rgb if stream.endswith("rgb_camera_info") else self.k_ir).update(msg)
        elif isinstance(msg, RawImage):
            which = "ir" if stream.endswith("/ir") else "rgb"
            name = f"{stream}@{msg.stamp_ns}"
            self.add_view(which, msg.stamp_ns, grey_image(msg, stream), name)

    def _pairs(self) -> list[tuple[Detection, Detection]]:
        rgb = sorted(self.views["rgb"], key=lambda sv: sv[0])
        stamps = np.array([s for s, _ in rgb], dtype=np.int64)
        pairs: list[tuple[Detection, Detection]] = []
        for stamp, ir in self.views["ir"]:
            if not len(stamps):
                break
            i = int(np.argmin(np.abs(stamps - stamp)))
            if abs(int(stamps[i]) - stamp) > self.max_pair_gap_ns:
                self.counts.reject("no colour frame with the board close enough in time")
                continue
            name = f"pair{len(pairs)}"
            rgb_view = dataclasses.replace(rgb[i][1], name=name)
            pairs.append((rgb_view, dataclasses.replace(ir, name=name)))
        return pairs

    def samples(self) -> int:
        return min(len(self.views["rgb"]), len(self.views["ir"]))

    def solve(self) -> Solution:
        k_rgb, k_ir = self.k_rgb.get(), self.k_ir.get()
        for which, k in (("rgb", k_rgb), ("ir", k_ir)):
            self.check_sizes(self.stream(which), k)
            for _, view in self.views[which]:  # folders of images: no stream
                check_size(view.name, view.image_size, k)
        pairs = self._pairs()
        if len(pairs) < self.min_views:
            raise CalibrationError(
                f"{len(pairs)} view pairs with the board in both the IR and the colour image "
                f"(rgb {len(self.views['rgb'])}, ir {len(self.views['ir'])} views with the board); "
                f"need at least {self.min_views}"
            )
        res = estimate_rgb_T_depth([p[0] for p in pairs], [p[1] for p in pairs], k_rgb, k_ir)
        gaps = pixel_gaps(pairs, k_rgb, k_ir, res.rgb_T_depth)
        t = res.rgb_T_depth[:3, 3] * 1000
        s = res.translation_std_m * 1000
        report = [
            f"registration from {len(pairs)} view pairs: depth camera at ({t[0]:.1f}, {t[1]:.1f}, "
            f"{t[2]:.1f}) mm in the colour camera frame (per-view spread {s[0]:.1f} / {s[1]:.1f} "
            f"/ {s[2]:.1f} mm)",
            f"mean pixel gap at the board corners: before {gaps.mean_before_px:.2f} px, "
            f"after {gaps.mean_after_px:.2f} px",
            *self.counts.lines("frames"),
        ]
        result: dict[str, object] = {
            "rgb_T_depth": res.rgb_T_depth.tolist(),
            "translation_std_m": res.translation_std_m.tolist(),
            "views_used": len(pairs),
            "mean_gap_before_px": gaps.mean_before_px,
            "mean_gap_after_px": gaps.mean_after_px,
            "per_view_gap_after_px": gaps.after_px,
            "rgb_intrinsics": msgspec.to_builtins(k_rgb),
            "depth_intrinsics": msgspec.to_builtins(k_ir),
        }
        return Solution(self.kind, result, report)
