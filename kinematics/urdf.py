"""URDF export of the arm, with capsules as cylinder-plus-sphere visual and collision shapes.

Pinocchio's joint placements become the URDF joint origins, so a URDF loader
(Pinocchio, meshcat via Pinocchio, ROS tools) reproduces the same kinematics.
"""

from __future__ import annotations

from xml.sax.saxutils import escape

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from kinematics.dh import static_part
from kinematics.model import ArmModel

__all__ = ["to_urdf"]

Array = NDArray[np.float64]


def _origin(t: Array) -> str:
    rpy = pin.rpy.matrixToRpy(np.ascontiguousarray(t[:3, :3]))
    xyz = t[:3, 3]
    return (
        f'<origin xyz="{xyz[0]:.12g} {xyz[1]:.12g} {xyz[2]:.12g}" '
        f'rpy="{rpy[0]:.12g} {rpy[1]:.12g} {rpy[2]:.12g}"/>'
    )


def _capsule_shapes(p0: Array, p1: Array, radius: float, rgba: str) -> str:
    """A cylinder along the segment plus a sphere at each end, for visual and collision."""
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    parts = []
    for tag in ("visual", "collision"):
        material = (
            f'<material name="arm"><color rgba="{rgba}"/></material>' if tag == "visual" else ""
        )
        for end in (p0, p1):
            t = np.eye(4)
            t[:3, 3] = end
            parts.append(
                f'<{tag}>{_origin(t)}<geometry><sphere radius="{radius:.6g}"/></geometry>'
                f"{material}</{tag}>"
            )
        if length > 1e-9:
            z = axis / length
            ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            x = np.cross(ref, z)
            x /= np.linalg.norm(x)
            y = np.cross(z, x)
            t = np.eye(4)
            t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, y, z, (p0 + p1) / 2
            parts.append(
                f'<{tag}>{_origin(t)}<geometry><cylinder radius="{radius:.6g}" '
                f'length="{length:.6g}"/></geometry>{material}</{tag}>'
            )
    return "".join(parts)


def to_urdf(arm: ArmModel, rgba: str = "1.0 0.8 0.0 1.0") -> str:
    """The arm as a URDF document.

    Links: ``base_link``, ``link_1`` .. ``link_n``, ``flange``, ``tool``.

    Args:
        arm: The arm model.
        rgba: Visual colour of the links.
    """
    cfg = arm.config
    model = arm.model
    # Capsules are given in DH frames; URDF link i is Pinocchio joint i's frame,
    # and dh_i = joint_i * Tx(a_i) Rx(alpha_i).
    link_of_frame = {
        "base": ("base_link", np.eye(4)),
        "flange": ("flange", np.eye(4)),
        "tool": ("tool", np.eye(4)),
    }
    for i, j in enumerate(cfg.joints, start=1):
        link_of_frame[f"dh_{i}"] = (f"link_{i}", static_part(j.a_m, j.alpha_rad))
    shapes: dict[str, list[str]] = {}
    for c in cfg.capsules:
        link, link_T_frame = link_of_frame[c.frame]
        p0 = link_T_frame[:3, :3] @ np.asarray(c.p0_m) + link_T_frame[:3, 3]
        p1 = link_T_frame[:3, :3] @ np.asarray(c.p1_m) + link_T_frame[:3, 3]
        shapes.setdefault(link, []).append(_capsule_shapes(p0, p1, c.radius_m, rgba))

    def link_xml(name: str) -> str:
        inertial = (
            '<inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/>'
            '<inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>'
        )
        return f'<link name="{name}">{inertial}{"".join(shapes.get(name, []))}</link>'

    out = [f'<?xml version="1.0"?>\n<robot name="{escape(cfg.name)}">', link_xml("base_link")]
    parent = "base_link"
    for i, j in enumerate(cfg.joints, start=1):
        placement = model.jointPlacements[i].homogeneous
        child = f"link_{i}"
        out.append(link_xml(child))
        out.append(
            f'<joint name="{escape(j.name)}" type="revolute"><parent link="{parent}"/>'
            f'<child link="{child}"/>{_origin(placement)}<axis xyz="0 0 1"/>'
            f'<limit lower="{j.lower_rad:.12g}" upper="{j.upper_rad:.12g}" '
            f'velocity="{j.velocity_rad_s:.12g}" effort="1000"/></joint>'
        )
        parent = child
    last = cfg.joints[-1]
    flange = static_part(last.a_m, last.alpha_rad) @ cfg.flange.matrix()
    for name, t, par in (("flange", flange, parent), ("tool", cfg.tool.matrix(), "flange")):
        out.append(link_xml(name))
        out.append(
            f'<joint name="{name}_joint" type="fixed"><parent link="{par}"/>'
            f'<child link="{name}"/>{_origin(t)}</joint>'
        )
    out.append("</robot>\n")
    return "\n".join(out)
