"""Drawing the AR overlay onto a camera's colour image.

Virtual parts are drawn face by face with a per-pixel depth: each face's pixels get
the depth of the face's plane along their ray, and a pixel is hidden where the
measured depth (registered into the colour image) is nearer by more than
``occlusion_tol_m``, so a part behind a person is hidden where the person is. Also:
the tracked skeletons (bones), the robot's protective envelope (each link capsule
grown by S_p, drawn as the outline of its end spheres, coloured by the override),
and the override as text.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from ar_overlay.geometry import Box
from kinematics.body import BONES
from kinematics.transforms import apply_transform
from sensors.pinhole import Intrinsics, distort, pixel_rays, project

__all__ = ["DrawnPart", "OverlayRenderer"]

Array = NDArray[np.float64]

#: The box's faces as corner indices (corners from :meth:`Box.corners`: x, y, z bits).
_FACES = (
    (0, 1, 3, 2),  # x-
    (4, 6, 7, 5),  # x+
    (0, 4, 5, 1),  # y-
    (2, 3, 7, 6),  # y+
    (0, 2, 6, 4),  # z-
    (1, 5, 7, 3),  # z+
)


@dataclass(frozen=True)
class DrawnPart:
    """A part to draw: its box, colour (0-255 RGB), and whether it is refused/colliding."""

    box: Box
    colour_rgb: tuple[int, int, int]
    refused: bool = False


class OverlayRenderer:
    """Draws for one colour camera.

    Args:
        k_rgb: The colour camera.
        rgb_T_base: Its pose: base -> colour camera.
        k_depth: The depth camera (for occlusion).
        rgb_T_depth: Registration.
        occlusion_tol_m: A measured surface must be this much nearer to hide a part.
    """

    def __init__(
        self,
        k_rgb: Intrinsics,
        rgb_T_base: Array,
        k_depth: Intrinsics,
        rgb_T_depth: Array,
        occlusion_tol_m: float = 0.02,
    ) -> None:
        self.k_rgb, self.k_depth = k_rgb, k_depth
        self.rgb_T_base = rgb_T_base
        self.rgb_T_depth = rgb_T_depth
        self.tol = occlusion_tol_m
        rays = pixel_rays(k_rgb)
        self.rays_z1 = rays / rays[..., 2:3]  # z = 1: t along them is the depth
        d = pixel_rays(k_depth)
        depth_rays_z1 = d / d[..., 2:3]
        # A depth pixel at depth z lands at z * (R ray) + t in the colour camera: the
        # rotated rays are the same every frame, kept flat, one array per coordinate.
        rotated = (depth_rays_z1 @ rgb_T_depth[:3, :3].T).reshape(-1, 3)
        self._ray_x, self._ray_y, self._ray_z = (np.ascontiguousarray(c) for c in rotated.T)
        self._window = np.ones((2, 2), np.uint8)

    def depth_in_rgb(self, depth_m: Array) -> Array:
        """The measured depth seen from the colour camera (inf where none), (H, W)."""
        k = self.k_rgb
        h, w = k.height, k.width
        t = self.rgb_T_depth[:3, 3]
        d = np.ravel(depth_m)
        z = d * self._ray_z + t[2]
        i = np.flatnonzero((d > 0) & (z > 0))
        d, z = d[i], z[i]
        xn, yn = (self._ray_x[i] * d + t[0]) / z, (self._ray_y[i] * d + t[1]) / z
        if k.distorted:
            xn, yn = distort(xn, yn, k.dist)
        iu, iv = np.round(k.fx * xn + k.cx), np.round(k.fy * yn + k.cy)
        ok = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
        landed = np.full(h * w, np.inf)
        # The nearest depth pixel landing on each colour pixel wins (a flat index takes
        # numpy's fast path of ufunc.at, a pair of index arrays does not) ...
        np.minimum.at(landed, (iv[ok] * w + iu[ok]).astype(np.intp), z[ok])
        # ... and so it does on the pixels right of and below it (a 2x2 minimum filter,
        # the border counting as far), so the coarser depth grid leaves no holes in the
        # occluder.
        out: Array = cv2.erode(
            landed.reshape(h, w),
            self._window,
            anchor=(1, 1),
            borderType=cv2.BORDER_CONSTANT,
            borderValue=np.inf,
        )
        return out

    def draw_parts(
        self, rgb: NDArray[np.uint8], parts: list[DrawnPart], measured_z: Array | None
    ) -> NDArray[np.bool_]:
        """Draw ``parts`` into ``rgb`` (in place); returns the mask of pixels drawn."""
        h, w = rgb.shape[:2]
        drawn: NDArray[np.bool_] = np.zeros((h, w), bool)
        seen = []
        for part in parts:
            corners_cam = apply_transform(self.rgb_T_base, part.box.corners())
            if (corners_cam[:, 2] <= 0.05).any():
                continue  # at or behind the lens
            u, v = project(self.k_rgb, corners_cam)
            # Corners in 1/16 pixel, as fillPoly takes them.
            seen.append(
                (part, corners_cam, np.round(np.stack([u, v], axis=1) * 16).astype(np.int32))
            )
        if not seen:
            return drawn
        # Everything happens inside the box around the parts' corners (one pixel more on
        # each side), not over the whole image: the pixels and their order are the same.
        fixed = np.concatenate([c for _, _, c in seen])
        x0, y0 = np.maximum((fixed.min(axis=0) >> 4) - 1, 0)
        x1, y1 = np.minimum((fixed.max(axis=0) >> 4) + 2, (w, h))
        if x0 >= x1 or y0 >= y1:
            return drawn
        zbuf = np.full((y1 - y0, x1 - x0), np.inf)
        colour = np.zeros((y1 - y0, x1 - x0, 3))
        rays = self.rays_z1[y0:y1, x0:x1]
        offset = np.array([x0, y0], np.int32) * 16
        for part, corners_cam, corners_px in seen:
            base = np.array([255, 40, 40]) if part.refused else np.asarray(part.colour_rgb)
            for face in _FACES:
                quad = corners_cam[list(face)]
                normal = np.cross(quad[1] - quad[0], quad[3] - quad[0])
                if normal @ quad[0] >= 0:
                    continue  # facing away
                mask = np.zeros(zbuf.shape, np.uint8)
                cv2.fillPoly(mask, [corners_px[list(face)] - offset], 1, shift=4)
                vv, uu = np.nonzero(mask)
                if not len(vv):
                    continue
                n = normal / np.linalg.norm(normal)
                # Depth of the face's plane along each pixel's ray (z = 1 rays).
                z = (n @ quad[0]) / (rays[vv, uu] @ n)
                nearer = z < zbuf[vv, uu]
                vv, uu, z = vv[nearer], uu[nearer], z[nearer]
                zbuf[vv, uu] = z
                shade = 0.55 + 0.45 * abs(float(n[2]))
                colour[vv, uu] = base * shade
        inside = np.isfinite(zbuf)
        if measured_z is not None:
            inside &= ~(measured_z[y0:y1, x0:x1] < zbuf - self.tol)  # something real is in front
        drawn[y0:y1, x0:x1] = inside
        roi = rgb[y0:y1, x0:x1]
        roi[inside] = (0.25 * roi[inside] + 0.75 * colour[inside]).astype(np.uint8)
        return drawn

    def draw_skeletons(
        self, rgb: NDArray[np.uint8], people: list[dict[str, Array]], colour: tuple[int, int, int]
    ) -> None:
        """The bones of each person (joint name -> base-frame position)."""
        for joints in people:
            for _, a, b, _ in BONES:
                if a in joints and b in joints:
                    self._line(rgb, joints[a], joints[b], colour, 2)

    def draw_envelope(
        self,
        rgb: NDArray[np.uint8],
        p0_m: Array,
        p1_m: Array,
        radius_m: Array,
        sp_m: float,
        scale: float,
    ) -> None:
        """Each link capsule grown by S_p: its end spheres' outlines, green to red as the
        override falls."""
        colour = (int(255 * (1 - scale)), int(200 * scale), 40)
        for a, b, r in zip(p0_m, p1_m, radius_m, strict=True):
            for end in (a, b):
                c = apply_transform(self.rgb_T_base, end)
                if c[2] <= 0.05:
                    continue
                u, v = project(self.k_rgb, c[None, :])
                px = (r + sp_m) * self.k_rgb.fx / c[2]
                if px < 4 * max(self.k_rgb.width, self.k_rgb.height):
                    cv2.circle(rgb, (int(u[0]), int(v[0])), int(px), colour, 1, cv2.LINE_AA)
            self._line(rgb, a, b, colour, 1)

    def draw_status(self, rgb: NDArray[np.uint8], text: str, stop: bool) -> None:
        """A status line (the override) in the top-left corner."""
        colour = (255, 40, 40) if stop else (255, 255, 255)
        cv2.rectangle(rgb, (0, 0), (8 + 9 * len(text), 24), (0, 0, 0), -1)
        cv2.putText(rgb, text, (4, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)

    def _line(
        self, rgb: NDArray[np.uint8], a: Array, b: Array, colour: tuple[int, int, int], width: int
    ) -> None:
        ca = apply_transform(self.rgb_T_base, np.asarray(a, dtype=float))
        cb = apply_transform(self.rgb_T_base, np.asarray(b, dtype=float))
        if ca[2] <= 0.05 or cb[2] <= 0.05:
            return
        u, v = project(self.k_rgb, np.stack([ca, cb]))
        lim = 10 * max(rgb.shape)
        if np.all(np.abs(u) < lim) and np.all(np.abs(v) < lim):
            p, q = (int(u[0]), int(v[0])), (int(u[1]), int(v[1]))
            cv2.line(rgb, p, q, colour, width, cv2.LINE_AA)
