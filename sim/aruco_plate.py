"""The ArUco plate on the tool, drawn into the simulator's images.

The plate is a thin oriented box for the depth camera (so its depth is right)
and, in the colour image, its pixels are painted with the marker's picture:
each pixel's ray is intersected with the plate's printed face and the picture
sampled there (pre-filtered, bilinear: anti-aliased edges, as a real lens gives).
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from kinematics.robot_config import ArucoPlateSpec
from sim.raycast import BOX, Buffers, pack

__all__ = ["PlateArtist", "plate_texture"]

Array = NDArray[np.float64]

#: Half thickness of the plate, metres.
HALF_THICKNESS_M = 0.002
#: Texels per metre of the marker picture.
TEXELS_PER_M = 4000


def plate_texture(spec: ArucoPlateSpec) -> tuple[NDArray[np.uint8], float]:
    """The plate's picture (grey, white margin around the marker) and its side, metres."""
    if not hasattr(cv2.aruco, spec.dictionary):
        raise ValueError(f"aruco_plate.dictionary: {spec.dictionary!r} is not an OpenCV dictionary")
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary))
    side_px = round(spec.marker_m * TEXELS_PER_M)
    marker = cv2.aruco.generateImageMarker(dictionary, spec.marker_id, side_px)
    border = round(spec.border_m * TEXELS_PER_M)
    image = np.pad(marker, border, constant_values=255)
    return np.ascontiguousarray(image), spec.marker_m + 2 * spec.border_m


class PlateArtist:
    """Makes the plate's solid and paints its picture.

    Args:
        spec: The plate.
        object_id: Its id in the rendered buffers.
        material: Its material (the white of the margin, for the shading).
    """

    def __init__(self, spec: ArucoPlateSpec, object_id: int, material: int) -> None:
        self.spec = spec
        self.object_id = object_id
        self.material = material
        texture, self.side_m = plate_texture(spec)
        # Pre-filtered to ~2 texels per image pixel at 1 m, then sampled bilinearly: the
        # corners the detector refines are anti-aliased as a real camera's would be.
        side = texture.shape[0] // 4
        self.texture = cv2.resize(texture, (side, side), interpolation=cv2.INTER_AREA).astype(
            np.float64
        )
        self.tool_T_plate = spec.tool_T_plate.matrix()

    def solid(self, base_T_tool: Array) -> tuple[Array, Array]:
        """The plate's solid row and ``base_T_plate``."""
        base_T_plate = base_T_tool @ self.tool_T_plate
        r = base_T_plate[:3, :3]
        # The printed face is the plate frame's z = 0 plane; the box lies behind it (+z).
        centre = base_T_plate[:3, 3] + r[:, 2] * HALF_THICKNESS_M
        half = np.array([self.side_m / 2, self.side_m / 2, HALF_THICKNESS_M])
        return pack(BOX, self.object_id, self.material, centre, half, rotation=r), base_T_plate

    def paint(
        self, rgb: NDArray[np.uint8], buf: Buffers, rays_cam: Array, cam_T_plate: Array
    ) -> None:
        """Paint the picture over the plate's pixels of ``rgb`` (in place).

        Args:
            rgb: The shaded colour image.
            buf: The buffers it was shaded from.
            rays_cam: Unit pixel rays of that camera, (H, W, 3).
            cam_T_plate: The plate's pose in that camera's frame.
        """
        vv, uu = np.nonzero(buf.object_id == self.object_id)
        if not len(vv):
            return
        rays = rays_cam[vv, uu]
        r, o = cam_T_plate[:3, :3], cam_T_plate[:3, 3]
        n = r[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (n @ o) / (rays @ n)
        p = rays * t[:, None] - o
        local = p @ r  # plate coordinates: x, y in the printed face
        h, w = self.texture.shape
        col = (local[:, 0] / self.side_m + 0.5) * w - 0.5
        row = (local[:, 1] / self.side_m + 0.5) * h - 0.5
        ok = np.isfinite(col) & np.isfinite(row)
        ok &= (col >= -0.5) & (col < w - 0.5) & (row >= -0.5) & (row < h - 0.5)
        # The sides of the box (not the face) keep the margin's shaded white.
        vv, uu, col, row = vv[ok], uu[ok], col[ok], row[ok]
        c0 = np.clip(np.floor(col).astype(int), 0, w - 2)
        r0 = np.clip(np.floor(row).astype(int), 0, h - 2)
        fc, fr = np.clip(col - c0, 0.0, 1.0), np.clip(row - r0, 0.0, 1.0)
        t = self.texture
        top = t[r0, c0] * (1 - fc) + t[r0, c0 + 1] * fc
        bottom = t[r0 + 1, c0] * (1 - fc) + t[r0 + 1, c0 + 1] * fc
        texel = (top * (1 - fr) + bottom * fr) / 255.0
        shade = 0.35 + 0.65 * buf.cos_incidence[vv, uu]
        grey = np.clip(texel * shade * 235.0 + 10.0, 0, 255).astype(np.uint8)
        rgb[vv, uu] = grey[:, None]
