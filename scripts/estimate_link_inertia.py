"""Estimate a DH arm's link inertias from its geometry and a mass per link, and print
them as robot-config TOML (``link_mass_kg``, ``link_com_m``, ``link_inertia_kg_m2``).

Each link ``i`` is taken as the solid cylinders along its two DH segments in its
joint's frame (``kinematics.robot_config.DHJoint.link_com_m``): from ``(0, 0, -d_i)``
up the joint's axis to the origin, then ``a_i`` along x; the link's mass is split over
them by length, a link of no length is a sphere of the given radius. Each cylinder's
inertia about its own centre (``m r^2 / 2`` along it, ``m (3 r^2 + L^2) / 12`` across)
is moved to the link's centre of mass (parallel axes). An estimate for a model's
gravity and inertial torques, not an identification: the robot config says so.

    python scripts/estimate_link_inertia.py configs/robots/lrmate200ib_opw.toml \\
        --mass 12 7.5 4.5 3.0 1.2 0.3 --radius 0.09 0.06 0.07 0.05 0.05 0.03
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from kinematics import load_robot_config


def _cylinder(
    mass: float, p0: np.ndarray, p1: np.ndarray, r: float
) -> tuple[np.ndarray, np.ndarray]:
    """Centre and inertia about the centre of a solid cylinder from ``p0`` to ``p1``."""
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    u = axis / length
    i_axis, i_perp = 0.5 * mass * r**2, mass * (3 * r**2 + length**2) / 12.0
    inertia = i_perp * np.eye(3) + (i_axis - i_perp) * np.outer(u, u)
    return 0.5 * (p0 + p1), inertia


def link_inertia(
    d_m: float, a_m: float, mass_kg: float, radius_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass (m) and inertia about it (kg m^2) of one link (module doc)."""
    segments = [(np.array([0.0, 0.0, -d_m]), np.zeros(3)), (np.zeros(3), np.array([a_m, 0, 0]))]
    segments = [(p0, p1) for p0, p1 in segments if np.linalg.norm(p1 - p0) > 1e-9]
    if not segments:
        return np.zeros(3), 0.4 * mass_kg * radius_m**2 * np.eye(3)
    total = sum(float(np.linalg.norm(p1 - p0)) for p0, p1 in segments)
    parts = [
        (mass_kg * float(np.linalg.norm(p1 - p0)) / total, *_cylinder(1.0, p0, p1, radius_m))
        for p0, p1 in segments
    ]
    com = sum(m * c for m, c, _ in parts) / mass_kg
    inertia = np.zeros((3, 3))
    for m, c, i_unit in parts:
        off = c - com
        inertia += m * i_unit + m * (off @ off * np.eye(3) - np.outer(off, off))
    return com, inertia


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("robot", type=Path)
    p.add_argument("--mass", type=float, nargs="+", required=True, help="kg per link")
    p.add_argument("--radius", type=float, nargs="+", required=True, help="m per link")
    args = p.parse_args()
    cfg = load_robot_config(args.robot)
    for j, m, r in zip(cfg.joints, args.mass, args.radius, strict=True):
        com, inertia = link_inertia(j.d_m, j.a_m, m, r)
        xx, xy, xz, yy, yz, zz = (
            inertia[a, b] for a, b in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
        )
        print(f"# {j.name}")
        print(f"link_mass_kg = {m}")
        print(f"link_com_m = [{com[0]:.4f}, {com[1]:.4f}, {com[2]:.4f}]")
        print(f"link_inertia_kg_m2 = [{xx:.5f}, {xy:.5f}, {xz:.5f}, {yy:.5f}, {yz:.5f}, {zz:.5f}]")


if __name__ == "__main__":
    main()
