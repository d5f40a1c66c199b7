"""One simulated RGB-D camera's renderers and state: its ray casters for the depth and
colour lenses, the static scene drawn once, and what a frozen camera repeats."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from kinematics.transforms import invert_transform
from sensors.pinhole import pixel_rays
from sim.aruco_plate import PlateArtist
from sim.raycast import Buffers, Raycaster, shade_rgb
from sim.scene import MATERIALS, CameraSpec

__all__ = ["SimCamera"]

Array = NDArray[np.float64]

#: Material id -> RGB, for shading the colour image.
COLOURS = np.zeros((max(MATERIALS) + 2, 3), dtype=np.float64)
for _mid, (_name, _rgb) in MATERIALS.items():
    COLOURS[_mid] = _rgb


@dataclass
class SimCamera:
    """A camera of the simulated cell (see the module docstring)."""

    spec: CameraSpec
    depth_rc: Raycaster
    rgb_rc: Raycaster
    depth_T_base: Array
    rgb_T_base: Array
    static_depth: Buffers
    static_rgb: Buffers
    scratch_depth: Buffers
    scratch_rgb: Buffers
    next_frame_ns: int
    #: The depth noise's and dropouts' random numbers (its own: a render thread draws
    #: them while the simulator's go on).
    rng: np.random.Generator
    frame: int = 0
    #: The last depth image sent (mm), repeated while the camera is frozen.
    last_depth_mm: NDArray[np.uint16] | None = None

    @classmethod
    def make(
        cls,
        spec: CameraSpec,
        static: Array,
        start_ns: int,
        rng: np.random.Generator,
        render: bool = True,
    ) -> SimCamera:
        """The camera of ``spec`` over the static solids ``static`` (drawn now unless
        ``render`` is False), its first frame at ``start_ns`` plus its phase."""
        base_T_depth = spec.rendered_base_T_depth()
        depth_T_base = invert_transform(base_T_depth)
        rgb_T_base = spec.rgb_from_depth().matrix() @ depth_T_base
        d, c = spec.depth, spec.rgb
        depth_rc = Raycaster(
            pixel_rays(d), d.fx, d.fy, d.cx, d.cy, margin_px=8.0 if d.distorted else 2.0
        )
        rgb_rc = Raycaster(
            pixel_rays(c), c.fx, c.fy, c.cx, c.cy, margin_px=8.0 if c.distorted else 2.0
        )
        return cls(
            spec=spec,
            depth_rc=depth_rc,
            rgb_rc=rgb_rc,
            depth_T_base=depth_T_base,
            rgb_T_base=rgb_T_base,
            static_depth=depth_rc.render(static, depth_T_base) if render else depth_rc.empty(),
            static_rgb=rgb_rc.render(static, rgb_T_base)
            if spec.render_rgb and render
            else rgb_rc.empty(),
            scratch_depth=depth_rc.empty(),
            scratch_rgb=rgb_rc.empty(),
            next_frame_ns=start_ns + int(spec.phase_s * 1e9),
            rng=rng,
        )

    def frame_ns(self, start_ns: int) -> int:
        """When frame number :attr:`frame` is exposed (cell time, ns), the simulation
        having started at ``start_ns``."""
        return start_ns + int(self.spec.phase_s * 1e9) + int(self.frame * 1e9 / self.spec.fps)

    def draw_rgb(
        self, solids: Array, plate: PlateArtist | None, base_T_plate: Array | None
    ) -> NDArray[np.uint8]:
        """The colour image of ``solids`` over the static scene, with the tool's ArUco
        plate painted on where it is given."""
        buf = self.rgb_rc.render(
            solids, self.rgb_T_base, onto=self.static_rgb.copy_into(self.scratch_rgb)
        )
        rgb = shade_rgb(buf, COLOURS)
        if plate is not None and base_T_plate is not None:
            plate.paint(rgb, buf, self.rgb_rc.rays, self.rgb_T_base @ base_T_plate)
        return rgb
